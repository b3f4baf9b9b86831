"""The simulated fisheye camera inside the actuator: a physically based renderer (no ROS).

What the camera sees (paper, Hardware section): from the flange of the first bellow, looking up
the actuator axis (+z of ``inflasense_base``), the underside of the first bellow's top sheet
(black fabric, white dashed ring and dots) with its circular cut-out; through it the next
bellow's sheet and cut-out, and so on up to the closed top lid. Each layer has its own height,
lateral shift and tilt (``SimState.layers``).

Model, and why:

* Camera: OpenCV fisheye (Kannala-Brandt, ROS "equidistant") projection
  ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``,
  ``theta = atan2(sqrt(x^2 + y^2), z)`` computed directly so 180 deg works [S]. ``k`` from a
  published ELP 180 deg calibration at 1920x1080 [S]; f ~ 250 px at 640x480 [D].
* Sheets: the fabric is inextensible [S], so the top sheet of bellow i, a flat annulus of width
  ``L = R - r_c`` between its cut-out seam and the rim, becomes a cone of slant ``L`` when the
  bellow of height ``h_i = z_i - z_{i-1}`` opens: the seam stays on the layer pose, the rim sits
  half-way down (top and bottom sheets are identical), ``sin(alpha) = (h_i / 2) / L``. A cone
  (not a flat tilted annulus) is the simplest shape consistent with a fixed slant, and it moves
  the paint toward the camera as the bellow opens the way real fabric does. The paint is mapped
  from the flat sheet by keeping the slant distance from the seam (circumferential compression
  is what the folds take up). The lid is the same with ``r_c = 0``.
* Light: an LED ring in the lens plane [S]: ``N_LEDS`` Lambertian emitters
  ``I = I0 cos^n(theta)``, irradiance ``E = sum I cos(incidence) / d^2`` [S], with the shadow
  of the cut-out rims below a sheet (a ray from an LED must pass every lower cut-out); the
  radiance of the matte fabric and paint is ``albedo E / pi``. Fixed exposure (below).
* One bounce of inter-reflection inside the bellows as a uniform term [A].
* Lens vignetting [A], photon shot noise (Gaussian with variance = mean: close to Poisson from
  tens of electrons up; the black fabric collects hundreds, and below that read noise rules),
  read noise, full well, PRNU, 10-bit ADC, gamma to 8 bit [A, docs/simulator.md]; optional
  MJPEG 8x8 block artefacts via ``cv2.imencode`` [S: the camera streams MJPEG at 100 fps];
  frame-to-frame LED flicker and a tiny in-plane jitter of each sheet
  (fabric flutter) [A].
* Faults (:mod:`inflasense_sim.faults`, carried in the state's nuisance vector): an LED of the
  ring dark, a smeared lens (blur, a wide halo of scattered light and the veil of the LEDs'
  light on the film), the camera slipped in its seat [A, docs/simulator.md].

Speed: per-pixel rays are precomputed; per frame the ray-plane and ray-cone intersections run
on a ``grid_step``-coarse grid (texture coordinates, shading and the signed distance to each
cut-out edge are smooth; at the default 8 px the frame differs from a per-pixel render by
0.4 DN on average, at most a fraction of a pixel of shift at paint edges in the periphery); the
layer masks are decided per full-resolution pixel from the upsampled signed distances (sharp
edges); the paint is sampled with one ``cv2.remap`` from a texture atlas; the shading is
computed on a small light map per layer in texture space; noise comes from a pre-drawn bank
shifted per frame. See :func:`render_benchmark`.
"""
from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from . import pattern
from .faults import (
    LED_DARK,
    LED_LOSS,
    SHIFT_DX,
    SHIFT_DY,
    SHIFT_TILT_X,
    SHIFT_TILT_Y,
    SMEAR,
)
from .nuisance import (
    LED_GAIN,
    LID_PRESS,
    LID_TWIST,
    SEAT_DX,
    SEAT_DY,
    SEAT_TILT_X,
    SEAT_TILT_Y,
    SHEET_FIELDS,
)
from .state import FAULT_AT, N_BELLOWS, RIG_AT, LayerPose, SimState

# --- camera [S/D, docs/simulator.md] -------------------------------------------------------------
#: Kannala-Brandt coefficients of a published ELP 180 deg calibration (1920x1080) [S].
ELP_D = (-0.079, 0.036, -0.042, 0.014)
#: The camera's turn in its seat about the actuator axis (rad) [A]: the paper does not say how
#: the image's rectangle lies against the Vicon axes; at 0 the image's long side (u) runs
#: along inflasense_base +x and its short side (v) along +y (docs/simulator.md, "The x/y
#: asymmetry"); at 90 deg u runs along +y and v along -x.
MOUNT_YAW_RAD = 0.0
#: Focal length (px) at 640x480 [D, docs/simulator.md: fx ~ 568 px at 1920x1080 scaled].
ELP_F_PX_640 = 250.0
#: Half field of view (rad) [S: 180 deg fisheye].
HALF_FOV_RAD = np.pi / 2
#: Relative illumination at the edge of the field (90 deg) [A: fisheye lenses keep 60-80 %].
VIGNETTING_AT_EDGE = 0.65
# --- sensor [A, docs/simulator.md: OV2710 class] -------------------------------------------------
FULL_WELL_E = 10000.0
READ_NOISE_E = 3.0
PRNU = 0.01
ADC_BITS = 10
GAMMA = 1.0 / 2.2
#: MJPEG quality of the simulated stream [A: UVC webcams stream at ~80].
JPEG_QUALITY = 80
#: LED flicker (relative, 1 sigma, per frame) [A, docs/simulator.md: ~1 %].
LED_FLICKER = 0.01
#: In-plane flutter of the fabric per frame: shift (m) and twist (rad), 1 sigma [A].
FLUTTER_SHIFT_M = 0.00005
FLUTTER_TWIST_RAD = 0.0015
# --- LED board [A: ELP LED boards carry 6-12 SMD LEDs around the lens] ---------------------------
N_LEDS = 8
LED_RING_RADIUS_M = 0.014
#: Emission exponent n in I0 cos^n [A: 120 deg SMD LED, half intensity at 60 deg -> n = 1].
LED_COS_EXPONENT = 1.0
#: Fixed exposure [A]: chosen once so that white paint (albedo 1) facing the ring on the axis at
#: 50 mm collects 60 % of full well; then, like the real camera on fixed settings, the image is
#: well exposed from ~25 mm up and saturates when the sheets come within a few mm of the LEDs
#: (the paper's "lighting drastically different below 20 mm").
EXPOSURE_REF_DISTANCE_M = 0.050
EXPOSURE_REF_FILL = 0.60
#: Light scattered once off the bellow's walls, as a fraction of the mean direct irradiance of
#: the sheet [A: one bounce off walls of mean albedo ~0.08: black poplin (0.04) with ~10 % of
#: its area painted white (0.75)]; it softens the rim shadows and lifts the unlit periphery.
INTERREFLECTION = 0.08
# --- geometry --------------------------------------------------------------------------------
#: Cut-out radii of rings 0..2 (m) and the painted dashed rings (offset from the cut-out edge,
#: width, m) [A], for other sensor models (the ToF beam) that need the same actuator.
CUTOUT_RADII_M = (pattern.CUTOUT_RADIUS_M,) * (N_BELLOWS - 1)
RING_OFFSET_M = pattern.RING_OFFSET_M
RING_WIDTH_M = pattern.RING_WIDTH_M
#: Height of the point of interest (marker frame centre) above the lid centre (m) [A].
POI_ABOVE_LID_M = 0.005
#: Closest a layer may come to the lens plane in the geometry (m) [A: numerical guard].
MIN_LAYER_Z_M = 0.0005
#: Colour of the grey scene on a colour sensor, B, G, R gains [A: cool-white LEDs].
BGR_GAINS = (1.04, 1.0, 0.95)
# --- a smeared lens (the ``smear`` fault, :mod:`inflasense_sim.faults`), at full strength ------
#: Blur of what passes the film, 1 sigma (px) [A: a fingerprint's ridges and droplets defocus
#: by a few pixels].
SMEAR_BLUR_PX = 2.5
#: Fraction of the light the film scatters into a wide halo, and the halo's width, 1 sigma (px)
#: [A: the veiling glare of a greasy or fogged lens takes 20-50 % of the light over tens of
#: degrees].
SMEAR_SCATTER = 0.4
SMEAR_HALO_PX = 40.0
#: The veil of LED light the film scatters straight into the lens, relative to the exposure's
#: reference (white paint at 50 mm) [D/A: the film is ~14 mm from the LEDs, the paint 50 mm,
#: so the film is lit ~10 times brighter; scattering ~1.5 % of it into the lens gives ~15 %].
SMEAR_VEIL = 0.15

_LIGHTMAP_N = 32                 # light map samples per side (4.5 mm on a 140 mm sheet)
_NOISE_MARGIN = 32               # noise bank margin (px) for per-frame shifts


@dataclass(frozen=True)
class _LayerGeom:
    """Per-frame geometry of one sheet."""

    R: np.ndarray          # 3x3 rotation, layer -> base
    c: np.ndarray          # ring / lid centre (base, m)
    rc: float              # cut-out radius (m), 0 for the lid
    sin_a: float
    cos_a: float
    tan_a: float


def rotation(tilt_x: float, tilt_y: float) -> np.ndarray:
    """Layer -> base rotation ``Ry(tilt_y) @ Rx(tilt_x)`` (tilt about base x first)."""
    cx, sx = np.cos(tilt_x), np.sin(tilt_x)
    cy, sy = np.cos(tilt_y), np.sin(tilt_y)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return ry @ rx


def state_for(elongation_m: float, lateral_m: Sequence[float] = (0.0, 0.0),
              tilt: Sequence[float] = (0.0, 0.0), t_ns: int = 0,
              p_gauge_pa: float = 0.0) -> SimState:
    """A hand-made :class:`SimState` for tests and previews (no plant needed).

    The four layers are evenly spaced up to the lid, ``POI_ABOVE_LID_M`` below the point of
    interest; the lateral shift and the tilt grow linearly with height (a sheared stack) and
    reach ``lateral_m`` and ``tilt`` (rad about x, y) at the lid.

    Args:
        elongation_m: z of the point of interest (m).
        lateral_m: (x, y) of the point of interest (m).
        tilt: (tilt_x, tilt_y) of the lid (rad).
        t_ns: time stamp (ns).
        p_gauge_pa: gauge pressure to store (Pa).
    """
    lid_z = max(float(elongation_m) - POI_ABOVE_LID_M, 4 * MIN_LAYER_Z_M)
    layers = []
    for i in range(N_BELLOWS):
        f = (i + 1) / N_BELLOWS
        layers.append(LayerPose(x=lateral_m[0] * f, y=lateral_m[1] * f, z=lid_z * f,
                                tilt_x=tilt[0] * f, tilt_y=tilt[1] * f))
    top = layers[-1]
    n = rotation(top.tilt_x, top.tilt_y)[:, 2]
    poi = (top.x + n[0] * POI_ABOVE_LID_M, top.y + n[1] * POI_ABOVE_LID_M,
           top.z + n[2] * POI_ABOVE_LID_M)
    return SimState(t_ns=int(t_ns), p_gauge_pa=float(p_gauge_pa), layers=tuple(layers),
                    poi=poi)


def mount_rotation(yaw_rad: float) -> np.ndarray:
    """The rotation ``inflasense_base`` -> camera frame of a camera turned by ``yaw_rad`` in its
    seat about the actuator axis (``MOUNT_YAW_RAD``)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def distort(theta: np.ndarray, d: Sequence[float]) -> np.ndarray:
    """Kannala-Brandt ``theta_d(theta)``."""
    t2 = theta * theta
    return theta * (1 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3]))))


def undistort(theta_d: np.ndarray, d: Sequence[float], theta_max: float = 1.75) -> np.ndarray:
    """Inverse of :func:`distort` on [0, theta_max] (monotone there for the ELP lens)."""
    th = np.linspace(0.0, theta_max, 20001)
    td = distort(th, d)
    if np.any(np.diff(td) <= 0):
        raise ValueError('distortion polynomial is not monotone up to the field limit')
    return np.interp(theta_d, td, th)


@lru_cache(maxsize=4)
def _atlas(pattern_seed: int, mm_per_px: float,
           lid_layout: str = pattern.DEFAULT_LID_LAYOUT
           ) -> tuple[np.ndarray, tuple, tuple, int, int]:
    """Texture atlas: level 0 tiles in the first row, half-resolution tiles below.

    Returns (atlas float32, level-0 tile origins, level-1 tile origins, side0, side1).
    """
    tex = pattern.pattern_textures(N_BELLOWS, mm_per_px, pattern_seed, lid_layout=lid_layout)
    s0 = tex[0].shape[0]
    lvl1 = [cv2.pyrDown(t) for t in tex]
    s1 = lvl1[0].shape[0]
    pad = 8
    w = N_BELLOWS * (s0 + pad) + pad
    h = s0 + s1 + 3 * pad
    atlas = np.full((h, w), pattern.ALBEDO_FABRIC, np.float32)
    o0, o1 = [], []
    for i in range(N_BELLOWS):
        x0 = pad + i * (s0 + pad)
        atlas[pad:pad + s0, x0:x0 + s0] = tex[i]
        atlas[2 * pad + s0:2 * pad + s0 + s1, x0:x0 + s1] = lvl1[i]
        o0.append((x0, pad))
        o1.append((x0, 2 * pad + s0))
    atlas.setflags(write=False)
    return atlas, tuple(o0), tuple(o1), s0, s1


def _nuisance_parts(state: SimState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The state's nuisances: per sheet (slip x, y, twist, wrinkle depth), the rig's (offsets
    ``nuisance.SEAT_DX`` ... ``LID_PRESS``) and the fault block (offsets of
    :mod:`inflasense_sim.faults`)."""
    nu = np.asarray(state.nuisance, dtype=np.float64)
    return (nu[:RIG_AT].reshape(N_BELLOWS, SHEET_FIELDS), nu[RIG_AT:FAULT_AT],
            nu[FAULT_AT:])


class FisheyeRenderer:
    """Renders what the ELP 180 deg camera inside the actuator sees for a :class:`SimState`.

    Args:
        width, height: image size (px); multiples of ``grid_step``.
        seed: seed of the sensor (PRNU, noise bank) and of the default frame RNG.
        f_px: focal length (px); default scales ``ELP_F_PX_640`` with the width.
        dist: Kannala-Brandt k1..k4.
        grid_step: coarse grid spacing (px) for the smooth per-frame quantities.
        jpeg_quality: MJPEG quality of the output (0: no compression, as YUYV).
        noise: sensor noise and frame-to-frame nuisances on (off gives the expected image).
        pattern_seed: layout of the painted pattern (one actuator).
        lid_layout: how the lid is painted (``pattern.LID_LAYOUTS``).
        mm_per_texel: texture resolution (mm).
        mount_yaw_rad: how the camera is turned in its seat about the actuator axis: the
            image's columns (u) run along ``inflasense_base`` x turned by this angle.
    """

    def __init__(self, width: int = 640, height: int = 480, seed: int = 0, *,
                 f_px: float | None = None, dist: Sequence[float] = ELP_D, grid_step: int = 8,
                 jpeg_quality: int = JPEG_QUALITY, noise: bool = True,
                 pattern_seed: int = pattern.PATTERN_SEED, mm_per_texel: float = 0.2,
                 mount_yaw_rad: float = MOUNT_YAW_RAD,
                 lid_layout: str = pattern.DEFAULT_LID_LAYOUT) -> None:
        if width % grid_step or height % grid_step:
            raise ValueError(f'image size {width}x{height} must be a multiple of '
                             f'grid_step {grid_step}')
        if not 0 <= jpeg_quality <= 100:
            raise ValueError(f'jpeg_quality must be in 0..100, got {jpeg_quality}')
        self.width, self.height = int(width), int(height)
        self.f = float(f_px if f_px is not None else ELP_F_PX_640 * width / 640.0)
        self.cx, self.cy = (width - 1) / 2.0, (height - 1) / 2.0
        self.dist = tuple(float(v) for v in dist)
        self.step = int(grid_step)
        self.jpeg_quality = int(jpeg_quality)
        self.noise = bool(noise)
        self.seed = int(seed)
        self.mount_yaw = float(mount_yaw_rad)
        #: base -> camera frame of the seated camera (a turn about the axis)
        self._R_mount = mount_rotation(self.mount_yaw)
        self._rng = np.random.default_rng([self.seed, 7])
        self._texel_m = mm_per_texel * 1e-3
        (self._atlas, self._o0, self._o1,
         self._s0, self._s1) = _atlas(int(pattern_seed), float(mm_per_texel),
                                      pattern.check_lid_layout(lid_layout))
        self.pattern_seed = int(pattern_seed)
        self.lid_layout = lid_layout
        self.outer_r = pattern.OUTER_RADIUS_M
        self.cutout_r = pattern.CUTOUT_RADIUS_M
        # coarse rays: sample j sits at full-res x = step (j + 0.5) - 0.5 (cv2.resize's grid)
        hc, wc = height // grid_step, width // grid_step
        xs = grid_step * (np.arange(wc) + 0.5) - 0.5
        ys = grid_step * (np.arange(hc) + 0.5) - 0.5
        self._rays = self._ray_dirs(*np.meshgrid(xs, ys))
        # full-res gain: vignetting x PRNU x image circle
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
        theta = self._theta_of_pixels(xx, yy)
        vig = 1.0 - (1.0 - VIGNETTING_AT_EDGE) * (np.minimum(theta, HALF_FOV_RAD)
                                                  / HALF_FOV_RAD) ** 2
        r_px = np.hypot((xx - self.cx), (yy - self.cy))
        r_edge = self.f * float(distort(np.array(HALF_FOV_RAD), self.dist))
        circle = np.clip(r_edge - r_px + 0.5, 0.0, 1.0)   # anti-aliased image circle
        srng = np.random.default_rng([self.seed, 1])
        prnu = 1.0 + PRNU * srng.standard_normal((height, width))
        self._gain = (vig * circle * prnu).astype(np.float32)
        m = _NOISE_MARGIN
        self._bank = srng.standard_normal((2, height + m, width + m)).astype(np.float32)
        self._bank[1] *= READ_NOISE_E
        levels = 2 ** ADC_BITS - 1
        code = np.round(np.arange(int(FULL_WELL_E) + 1) * (levels / FULL_WELL_E)) / levels
        self._lut = np.round(255.0 * code ** GAMMA).astype(np.uint8)
        e_ref = N_LEDS / EXPOSURE_REF_DISTANCE_M ** 2       # on-axis irradiance, I0 = 1
        self._exposure = EXPOSURE_REF_FILL * FULL_WELL_E / e_ref
        ang = 2 * np.pi * np.arange(N_LEDS) / N_LEDS
        self._leds = np.stack([LED_RING_RADIUS_M * np.cos(ang), LED_RING_RADIUS_M * np.sin(ang),
                               np.zeros(N_LEDS)], axis=1)
        g = np.linspace(-self.outer_r, self.outer_r, _LIGHTMAP_N)
        gx, gy = np.meshgrid(g, g)
        self._lm_x, self._lm_y = gx.ravel().astype(np.float32), gy.ravel().astype(np.float32)
        self._lm_r = np.hypot(self._lm_x, self._lm_y)
        self._lm_on_sheet = self._lm_r <= self.outer_r
        self._lm_ux = self._lm_x / np.maximum(self._lm_r, 1e-9)
        self._lm_uy = self._lm_y / np.maximum(self._lm_r, 1e-9)

    # --- projection ------------------------------------------------------------------------
    def _theta_of_pixels(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        rd = np.hypot((u - self.cx) / self.f, (v - self.cy) / self.f)
        return undistort(rd, self.dist)

    def _ray_dirs(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit rays (3, ...) float32 of pixels (u, v); theta clipped below the lens plane."""
        x, y = (u - self.cx) / self.f, (v - self.cy) / self.f
        rd = np.hypot(x, y)
        theta = np.minimum(undistort(rd, self.dist), np.deg2rad(89.5))
        phi = np.arctan2(y, x)
        st = np.sin(theta)
        return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)]).astype(np.float32)

    @property
    def mount_rotation(self) -> np.ndarray:
        """The rotation ``inflasense_base`` -> camera frame of the camera turned in its seat
        (``camera_info()`` describes the camera frame)."""
        return self._R_mount.copy()

    def pixel_rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions (N, 3) of pixels ``uv`` (N, 2), as the renderer casts them."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return self._ray_dirs(uv[:, 0], uv[:, 1]).T.astype(np.float64)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of 3D points (N, 3) in ``inflasense_base`` (m)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3) @ self._R_mount.T
        rho = np.hypot(p[:, 0], p[:, 1])
        theta = np.arctan2(rho, p[:, 2])
        td = distort(theta, self.dist)
        with np.errstate(invalid='ignore', divide='ignore'):
            s = np.where(rho > 0, td / rho, 0.0)
        return np.stack([self.f * p[:, 0] * s + self.cx, self.f * p[:, 1] * s + self.cy], axis=1)

    def camera_info(self) -> dict:
        """Intrinsics as sensor_msgs/CameraInfo content (plain values, ROS field names)."""
        f, cx, cy = self.f, self.cx, self.cy
        return {'width': self.width, 'height': self.height,
                'distortion_model': 'equidistant',
                'D': list(self.dist),
                'K': [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
                'R': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                'P': [f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]}

    # --- geometry ------------------------------------------------------------------------
    def _layer_geoms(self, state: SimState) -> list[_LayerGeom]:
        """Each sheet's geometry in the camera's frame: the state's layer poses seen from where
        the camera sits in its seat, with the wrinkle depth of the fabric's folds."""
        out = []
        z_prev = 0.0
        n = len(state.layers)
        sheets, seat, fault = _nuisance_parts(state)
        dx, dy = seat[SEAT_DX], seat[SEAT_DY]
        tx, ty = seat[SEAT_TILT_X], seat[SEAT_TILT_Y]
        if fault[SHIFT_DX:SHIFT_TILT_Y + 1].any():     # the camera slipped out of its seat
            dx, dy = dx + fault[SHIFT_DX], dy + fault[SHIFT_DY]
            tx, ty = tx + fault[SHIFT_TILT_X], ty + fault[SHIFT_TILT_Y]
        # base -> camera: the seat's offset and tilt (play), then the camera's turn in it
        R_cam = self._R_mount @ rotation(tx, ty).T
        d_cam = np.array([dx, dy, 0.0])
        for i, lay in enumerate(state.layers):
            lid = i == n - 1
            z = max(lay.z, z_prev + MIN_LAYER_Z_M, MIN_LAYER_Z_M * (i + 1))
            rc = 0.0 if lid else self.cutout_r
            slant = self.outer_r - rc
            # the grip's push moves the lid's centre, not its rim: the lid's cone deepens
            press = seat[LID_PRESS] if lid else 0.0
            drop = min(max(z - press - z_prev, 0.0) / 2.0 * (1.0 + sheets[i, 3]) + press,
                       0.95 * slant)
            drop = max(drop, 0.0)
            sin_a = drop / slant
            cos_a = float(np.sqrt(1.0 - sin_a * sin_a))
            R = R_cam @ rotation(lay.tilt_x, lay.tilt_y)
            c = R_cam @ (np.array([lay.x, lay.y, z]) - d_cam)
            out.append(_LayerGeom(R=R, c=c, rc=rc, sin_a=sin_a, cos_a=cos_a,
                                  tan_a=sin_a / cos_a))
            z_prev = z
        return out

    def _light_maps(self, geoms: list[_LayerGeom],
                    led_flux: np.ndarray | None = None) -> np.ndarray:
        """Irradiance (I0 = 1) on every sheet at flat-sheet grid points: (n, N, N) float32.

        A ray from an LED reaches sheet k only through every cut-out below it (the cut-out rims
        cast the only shadows of a ring co-planar with the lens). All sheets in one batch.
        ``led_flux``: each LED's flux relative to I0 (N_LEDS; default all 1).
        """
        n = len(geoms)
        rc = np.array([g.rc for g in geoms], np.float32)[:, None]
        ca = np.array([g.cos_a for g in geoms], np.float32)[:, None]
        sa = np.array([g.sin_a for g in geoms], np.float32)[:, None]
        ta = np.array([g.tan_a for g in geoms], np.float32)[:, None]
        X, Y, rf = self._lm_x[None], self._lm_y[None], self._lm_r[None]    # (1, M)
        ell = rf - rc
        on = ell > 0
        rho = np.where(on, rc + ell * ca, rf)
        sc = rho / np.maximum(rf, 1e-9)
        zl = np.where(on, -ell * sa, 0.0)
        s = np.where(on, ta, 0.0)
        inv = 1.0 / np.sqrt(1.0 + s * s)
        local = np.stack([X * sc, Y * sc, zl])                            # (3, n, M)
        nloc = np.stack([-s * inv * self._lm_ux[None], -s * inv * self._lm_uy[None],
                         -inv * np.ones_like(X)])
        Rs = np.stack([g.R for g in geoms]).astype(np.float32)             # (n, 3, 3)
        cs = np.stack([g.c for g in geoms]).astype(np.float32)             # (n, 3)
        P = np.einsum('kij,jkm->ikm', Rs, local) + cs.T[:, :, None]        # base (3, n, M)
        nb = np.einsum('kij,jkm->ikm', Rs, nloc)
        led = self._leds.astype(np.float32)                                # (L, 3)
        wx = led[:, 0] - P[0][..., None]                                   # (n, M, L)
        wy = led[:, 1] - P[1][..., None]
        wz = led[:, 2] - P[2][..., None]
        inv_d2 = 1.0 / (wx * wx + wy * wy + wz * wz)
        # cos(incidence) = n.w / d and cos(emission) = -w_z / d (the LEDs face +z), over d^2
        e = nb[0][..., None] * wx + nb[1][..., None] * wy + nb[2][..., None] * wz
        np.maximum(e, 0.0, out=e)
        if LED_COS_EXPONENT == 1.0:
            e *= np.maximum(-wz, 0.0)
            e *= inv_d2
            e *= inv_d2
        else:
            inv_d = np.sqrt(inv_d2)
            e *= (np.maximum(-wz, 0.0) * inv_d) ** np.float32(LED_COS_EXPONENT)
            e *= inv_d * inv_d2
        for j in range(n - 1):
            gj = geoms[j]
            Rt = gj.R.T.astype(np.float32)
            q = P[:, j + 1:] - cs[j][:, None, None]                         # (3, n-j-1, M)
            pj = np.einsum('ij,jkm->ikm', Rt, q)
            lj = (led - cs[j]) @ Rt.T                                       # (L, 3) in frame j
            with np.errstate(divide='ignore', invalid='ignore'):
                # a segment parallel to the plane gives u = +-inf or nan: never "blocked"
                u = -lj[:, 2] / (pj[2][..., None] - lj[:, 2])
            hx = lj[:, 0] + u * (pj[0][..., None] - lj[:, 0])
            hy = lj[:, 1] + u * (pj[1][..., None] - lj[:, 1])
            with np.errstate(invalid='ignore'):
                blocked = (u > 0) & (u < 1) & (hx * hx + hy * hy >= np.float32(gj.rc ** 2))
            np.copyto(e[j + 1:], 0.0, where=blocked)
        if led_flux is not None:
            e *= np.asarray(led_flux, np.float32)
        e = e.sum(axis=2)
        e += np.float32(INTERREFLECTION) * e[:, self._lm_on_sheet].mean(axis=1, keepdims=True)
        return e.reshape(n, _LIGHTMAP_N, _LIGHTMAP_N)

    def _coarse_layers(self, geoms: list[_LayerGeom], levels: Sequence[int],
                       jitters: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every sheet on the coarse grid, in one batch.

        Args:
            geoms: the sheets' geometry.
            levels: texture level per sheet (0 full, 1 half resolution).
            jitters: (n, 3) in-plane flutter per sheet: shift x, y (m), twist (rad).

        Returns:
            atlas coordinates (n, h, w, 2), flat-sheet coordinates (2, n, h, w) (m) and the
            signed distance of the ray's crossing of the ring plane outside the cut-out
            (m, n x h x w).
        """
        def col(v: object) -> np.ndarray:
            return np.asarray(v, np.float32).reshape(-1, 1, 1)

        dx, dy, dz = self._rays
        Rt = np.stack([g.R.T for g in geoms])
        o = -np.einsum('kij,kj->ki', Rt, np.stack([g.c for g in geoms]))
        lx = col(Rt[:, 0, 0]) * dx + col(Rt[:, 0, 1]) * dy + col(Rt[:, 0, 2]) * dz
        ly = col(Rt[:, 1, 0]) * dx + col(Rt[:, 1, 1]) * dy + col(Rt[:, 1, 2]) * dz
        lz = col(Rt[:, 2, 0]) * dx + col(Rt[:, 2, 1]) * dy + col(Rt[:, 2, 2]) * dz
        ox, oy, oz = col(o[:, 0]), col(o[:, 1]), col(o[:, 2])
        rc = col([g.rc for g in geoms])
        tan_a = col([g.tan_a for g in geoms])
        cos_a = col([g.cos_a for g in geoms])
        # ring plane: signed distance of the crossing outside the cut-out
        tp = -oz / np.maximum(lz, 1e-4)
        m = np.hypot(ox + tp * lx, oy + tp * ly) - rc
        m[lz <= 1e-4] = 1.0       # ray never reaches the plane: it sees this sheet
        # cone: s^2 (x^2 + y^2) = (s rc - z)^2, lower nappe; the exit root of the solid cone
        s2 = tan_a * tan_a
        q0 = tan_a * rc - oz
        A = s2 * (lx * lx + ly * ly) - lz * lz
        B = 2 * s2 * (ox * lx + oy * ly) + 2 * q0 * lz
        C = s2 * (ox * ox + oy * oy) - q0 * q0
        disc = np.sqrt(np.maximum(B * B - 4 * A * C, 0.0))
        t = (2 * C) / np.minimum(-B - disc, -1e-9)
        hx, hy = ox + t * lx, oy + t * ly
        rho = np.hypot(hx, hy)
        # back to the flat sheet: keep the slant distance from the seam
        scale = (rc + np.maximum(rho - rc, 0.0) / cos_a) / np.maximum(rho, 1e-6)
        fx, fy = hx * scale, hy * scale
        if np.any(jitters):
            sx, sy, tw = col(jitters[:, 0]), col(jitters[:, 1]), col(jitters[:, 2])
            fx, fy = fx - tw * fy + sx, fy + tw * fx + sy
        # beyond the rim (grazing rays) stay on the tile's unpainted border, never in the next
        # tile; this also keeps cv2.remap on its fast in-range path
        lim = self.outer_r
        np.clip(fx, -lim, lim, out=fx)
        np.clip(fy, -lim, lim, out=fy)
        x0, y0, cen, inv_tex = [], [], [], []
        for k, lev in enumerate(levels):
            (ax, ay), side = (self._o0[k], self._s0) if lev == 0 else (self._o1[k], self._s1)
            x0.append(ax)
            y0.append(ay)
            cen.append((side - 1) / 2.0)
            inv_tex.append(1.0 / (self._texel_m * (1 << lev)))
        uv = np.empty(fx.shape + (2,), np.float32)
        uv[..., 0] = fx * col(inv_tex) + (col(cen) + col(x0))
        uv[..., 1] = fy * col(inv_tex) + (col(cen) + col(y0))
        return uv, np.stack([fx, fy]), m

    # --- rendering -----------------------------------------------------------------------
    def expected_electrons(self, state: SimState,
                           rng: np.random.Generator | None = None) -> np.ndarray:
        """Noise-free signal (electrons, float32 H x W) before the sensor: the scene alone.

        With ``rng`` the frame-to-frame nuisances (LED flicker, fabric flutter) are drawn from it.
        """
        geoms = self._layer_geoms(state)
        W, H, st = self.width, self.height, self.step
        hc, wc = H // st, W // st
        flicker = 1.0
        if rng is not None:
            flicker = 1.0 + LED_FLICKER * float(rng.standard_normal())
        sc = np.float32((_LIGHTMAP_N - 1) / (2 * self.outer_r))
        off = np.float32(self.outer_r) * sc
        sheets, seat, fault = _nuisance_parts(state)
        led_flux = None
        if fault[LED_LOSS] > 0.0:                      # an LED of the ring failed
            led_flux = np.ones(N_LEDS)
            led_flux[int(round(fault[LED_DARK])) % N_LEDS] -= min(fault[LED_LOSS], 1.0)
        lms = self._light_maps(geoms, led_flux)
        n = len(geoms)
        flicker *= 1.0 + seat[LED_GAIN]               # the LEDs' level
        # the fabric's slip on each sheet (in the sheet's own frame, whose axes are the base's
        # for an untilted layer however the camera is turned), and the grip's twist shared out
        # along the stack
        jit = sheets[:n, :3].copy()
        jit[:, 2] += seat[LID_TWIST] * (np.arange(n) + 1.0) / n
        if rng is not None:
            jit += rng.standard_normal((n, 3)) * [FLUTTER_SHIFT_M, FLUTTER_SHIFT_M,
                                                  FLUTTER_TWIST_RAD]
        levels = [1 if g.c[2] / self.f > 1.5 * self._texel_m else 0 for g in geoms]
        uv_all, flat_all, m_all = self._coarse_layers(geoms, levels, jit)
        uv_full = sm_full = None
        box = (0, hc, 0, wc)
        open_c = None          # coarse cells that see past every lower sheet
        open_f = None          # the same at full resolution (sharp edges), inside ``box``
        m_f = None             # previous sheet's signed distance, full res, inside its box
        prev_box = box
        for k in range(n):
            if k:
                rows = np.flatnonzero(open_c.any(axis=1))
                cols = np.flatnonzero(open_c.any(axis=0))
                if rows.size == 0:
                    break
                # two coarse cells of margin: cv2.resize replicates at the block border
                box = (max(rows[0] - 2 + prev_box[0], 0), min(rows[-1] + 3 + prev_box[0], hc),
                       max(cols[0] - 2 + prev_box[2], 0), min(cols[-1] + 3 + prev_box[2], wc))
            r0, r1, c0, c1 = box
            uv = uv_all[k, r0:r1, c0:c1]
            flat = flat_all[:, k, r0:r1, c0:c1]
            m = m_all[k, r0:r1, c0:c1]
            fr = (slice(r0 * st, r1 * st), slice(c0 * st, c1 * st))
            size = ((c1 - c0) * st, (r1 - r0) * st)
            sm = np.empty(m.shape + (2,), np.float32)      # shading and cut-out distance
            sm[..., 0] = cv2.remap(lms[k], flat[0] * sc + off, flat[1] * sc + off,
                                   cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            sm[..., 1] = m
            uv_up = cv2.resize(uv, size, interpolation=cv2.INTER_LINEAR)
            sm_up = cv2.resize(sm, size, interpolation=cv2.INTER_LINEAR)
            m_up = sm_up[..., 1]
            if k == 0:
                uv_full, sm_full = uv_up, sm_up
                open_f = m_up < 0
                open_c = m < 0
            else:
                pr0, _, pc0, _ = prev_box
                sub = (slice((r0 - pr0) * st, (r1 - pr0) * st),
                       slice((c0 - pc0) * st, (c1 - pc0) * st))
                open_f = open_f[sub] & (m_f[sub] < 0) if k > 1 else open_f[sub]
                mask = open_f.view(np.uint8)
                cv2.copyTo(uv_up, mask, uv_full[fr])
                cv2.copyTo(sm_up, mask, sm_full[fr])
                csub = (slice(r0 - pr0, r1 - pr0), slice(c0 - pc0, c1 - pc0))
                open_c = open_c[csub] & (m < 0)
            m_f = m_up
            prev_box = box
        albedo = cv2.remap(self._atlas, uv_full, None, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
        e = cv2.multiply(albedo, np.ascontiguousarray(sm_full[..., 0]),
                         scale=self._exposure * flicker)
        e *= self._gain
        return e

    def _smeared(self, e: np.ndarray, s: float) -> np.ndarray:
        """The signal ``e`` (electrons) through a smeared lens of strength ``s`` (0..1): blurred,
        part of it scattered into a wide halo, and the veil of the LEDs' light on the film."""
        core = cv2.GaussianBlur(e, (0, 0), SMEAR_BLUR_PX * s)
        # the halo on an eighth of the resolution: a blur tens of pixels wide is smooth
        q = 8
        small = cv2.resize(e, (self.width // q, self.height // q), interpolation=cv2.INTER_AREA)
        small = cv2.GaussianBlur(small, (0, 0), SMEAR_HALO_PX / q)
        halo = cv2.resize(small, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        a = np.float32(SMEAR_SCATTER * s)
        out = core * (np.float32(1.0) - a) + halo * a
        veil = np.float32(SMEAR_VEIL * s * EXPOSURE_REF_FILL * FULL_WELL_E)
        out += self._gain * veil
        return out

    def render(self, state: SimState, rng: np.random.Generator | None = None,
               encoding: str = 'mono8') -> np.ndarray:
        """One camera frame of ``state``.

        Args:
            state: the plant state to image.
            rng: frame randomness (noise shifts, flicker, flutter); default the renderer's own
                generator (seeded by ``seed``: the same sequence of frames every run).
            encoding: 'mono8' (H x W) or 'bgr8' (H x W x 3).

        Returns:
            uint8 image.
        """
        if encoding not in ('mono8', 'bgr8'):
            raise ValueError(f"encoding must be 'mono8' or 'bgr8', got {encoding!r}")
        if rng is None:
            rng = self._rng
        if not self.noise:
            rng = None
        e = self.expected_electrons(state, rng)
        # optics: the lens blurs by about a pixel (also anti-aliases the sheet edges)
        e = cv2.GaussianBlur(e, (5, 5), 0.7)
        smear = state.nuisance[FAULT_AT + SMEAR]
        if smear > 0.0:
            e = self._smeared(e, min(float(smear), 1.0))
        if rng is not None:
            m = _NOISE_MARGIN
            oy, ox, oy2, ox2 = (int(v) for v in rng.integers(0, m + 1, 4))
            n1 = self._bank[0, oy:oy + self.height, ox:ox + self.width]
            n2 = self._bank[1, oy2:oy2 + self.height, ox2:ox2 + self.width]
            np.clip(e, 0.0, 2 * FULL_WELL_E, out=e)
            cv2.accumulateProduct(cv2.sqrt(e), n1, e)     # shot noise: sigma^2 = mean
            cv2.accumulate(n2, e)    # the bank's second plane is pre-scaled to the read noise
        # 10-bit ADC and gamma in one table indexed by whole electrons
        np.clip(e, 0.0, FULL_WELL_E, out=e)
        img = np.take(self._lut, e.astype(np.uint16))
        if encoding == 'bgr8':
            img = cv2.merge([cv2.convertScaleAbs(img, alpha=gain) for gain in BGR_GAINS])
        if self.jpeg_quality > 0:
            ok, buf = cv2.imencode('.jpg', img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        return img


def render_benchmark(n: int = 200, jpeg_quality: int = JPEG_QUALITY,
                     single_thread: bool = True) -> dict[str, float]:
    """Time :meth:`FisheyeRenderer.render` over ``n`` frames of varying states; print figures.

    Wall time (``time.perf_counter``) and the process's CPU time are both reported: on a
    shared machine the wall figure includes waiting for the core.

    Args:
        n: frames to render.
        jpeg_quality: MJPEG quality (0: no compression).
        single_thread: restrict OpenCV to one thread (the speed target is for one core).

    Returns:
        ``{'ms_mean', 'ms_p50', 'ms_p95', 'ms_min', 'fps', 'cpu_ms_mean', 'cpu_ms_p50'}``
        (per frame; wall unless cpu).
    """
    old = cv2.getNumThreads()
    if single_thread:
        cv2.setNumThreads(1)
    try:
        r = FisheyeRenderer(jpeg_quality=jpeg_quality)
        rng = np.random.default_rng(0)
        states = [state_for(e, (8e-3 * np.cos(e * 40), 8e-3 * np.sin(e * 40)))
                  for e in np.linspace(0.010, 0.090, 25)]
        for s in states[:3]:
            r.render(s, rng)
        times, cpus = [], []
        for i in range(n):
            c0, t0 = time.process_time(), time.perf_counter()
            r.render(states[i % len(states)], rng)
            times.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
    finally:
        cv2.setNumThreads(old)
    ms = np.asarray(times) * 1e3
    cpu = np.asarray(cpus) * 1e3
    res = {'ms_mean': float(ms.mean()), 'ms_p50': float(np.percentile(ms, 50)),
           'ms_p95': float(np.percentile(ms, 95)), 'ms_min': float(ms.min()),
           'fps': float(1e3 / ms.mean()), 'cpu_ms_mean': float(cpu.mean()),
           'cpu_ms_p50': float(np.percentile(cpu, 50))}
    print(f'render {r.width}x{r.height} (jpeg {jpeg_quality}, '
          f'{"1 thread" if single_thread else "cv2 default threads"}, {n} frames): '
          f'wall mean {res["ms_mean"]:.2f} ms, p50 {res["ms_p50"]:.2f} ms, '
          f'p95 {res["ms_p95"]:.2f} ms, min {res["ms_min"]:.2f} ms ({res["fps"]:.0f} frames/s); '
          f'CPU mean {res["cpu_ms_mean"]:.2f} ms, p50 {res["cpu_ms_p50"]:.2f} ms')
    return res

