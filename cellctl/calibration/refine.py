"""Bundle adjustment of the hand-eye unknowns, the robot's pose errors and (optionally) the intrinsics.

Model (closed_form's notation): corner k of view i is seen at project(X^-1 B_i Y p_k; K). X and Y are
perturbed as X = (R_X0 exp([w_X]x), t_X0 + v_X), the same for Y, so the 12 pose parameters are small
rotation vectors about the transform's own axes (the camera's axes for camera_in_tcp) and
translation offsets in the frame the transform maps into. Further global unknowns, each in units
of its prior sigma with a prior pseudo-observation of zero: the free intrinsics (fx, fy, cx, cy,
k1, k2: value = nominal + sigma * u) and, with a robot model (robot_error.RobotKinematics), the
robot's 12 kinematic parameter errors. Each reported robot pose gets its own small correction too,
a pseudo-observation of zero with the robot's per-pose sigma.

Noise model, estimated from the data (variance component estimation, Foerstner 1979): the corner
pixels, the robot poses' rotations and their translations each have their own unknown variance.
After each adjustment each group's variance factor v^T P v / r (r its share of the redundancy)
rescales its sigma; a few rounds make them about 1. So the pixel sigma comes from the residuals,
not an assumed corner noise, and the robot's per-pose sigma from how far the views need its poses
moved. With a robot model, the kinematic errors' sigma (one for the six lengths, one for the six
joint offsets) is a variance component too: the spec's sigma is its prior, worth
KINEMATIC_PRIOR_DOF observations, and the parameters the views determine (redundancy share
1 - their posterior variance) are the others, so an arm better or worse than the spec gets its own
sigma, and so do the parameters the views cannot see (robot_error.INSEPARABLE: the joint-6 offset
and the flange length act exactly as a change of camera_in_tcp, the joint-1 offset and the shoulder
height as one of the base frame), which are left out of the pooling. The covariance of the globals
is then (J^T P J)^-1 of the final adjustment: the intrinsics' and the kinematics' prior uncertainty
and the robot's pose errors propagate into X's sigma through their correlations. Where part of a
pose parameter's variance rests on a sigma the data alone estimated with few degrees of freedom (the
robot poses', ~10 with 20 views), its sigma is widened so that 3 sigma is the Student-t interval of a
Gaussian's 3 sigma (Satterthwaite; _tail_factors).

Gross corner errors: the robust (soft-L1) pass is repeated at the robot pose sigma the views show
(a robust variance factor; _robust_pass), then corners whose residual exceeds CORNER_OUTLIER_K
robust sigmas (per coordinate) are dropped before the plain passes.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cellctl.calibration.robot_error import INSEPARABLE, LENGTH_SIGMA_M, OFFSET_SIGMA_RAD, RobotKinematics
from cellctl.errors import CalibrationError
from cellctl.formats import CameraModel
from cellctl.geometry import invert_transform, make_transform, rotvec_to_matrix
from cellctl.kinematics import KinematicError

INTRINSICS = ("fx", "fy", "cx", "cy", "k1", "k2")
CORNER_OUTLIER_K = 4.5  # robust sigmas (per coordinate) beyond which a corner is a gross error
CORNER_OUTLIER_FLOOR_PX = 0.3
VCE_ROUNDS = 6
# The IRB 4600 spec's kinematic sigma counts as this many observations of the arm's own (an
# inverse-gamma prior): 20 views determine about ten of the twelve parameters, so the data outweigh it.
KINEMATIC_PRIOR_DOF = 2.0
# An arm further off than this many times the spec is no intact IRB 4600: what the views need beyond
# it goes to the per-pose errors (poses recorded while moving, a wrong tool frame), not the kinematics.
KINEMATIC_SIGMA_MAX_FACTOR = 3.0
PIXEL_SIGMA_FLOOR = 0.01
ROBUST_SCALE = 3.0  # the soft-L1 pass's scale, in pixel sigmas
ROBUST_ROUNDS = 4  # soft-L1 passes at most, the robot pose sigma re-estimated after each
ROBUST_SETTLED = (0.5, 2.0)  # the robot's variance factors within this: its sigma stands
# The robust pass's pose sigma at most (m, rad): beyond it the views do not fit one rigid mount
# (handeye refuses them) and freer poses would leave the mount undetermined.
ROBUST_ROBOT_SIGMA_MAX = (0.02, 0.02)
ROBUST_GROWTH_MAX = 10.0  # the pose sigma grows at most this much per robust pass (the fit follows it)
CHI2_3_MEDIAN_OVER_3 = 0.789  # the median of chi-square(3) / 3: the median view's factor of a true sigma
TAIL_PROBABILITY = 0.99865  # a Gaussian's 3 sigma, one-sided: the sigma's tail factors match it
# The variance components whose sigma the data alone estimate (no prior): the tail factors' sources. The
# arm's kinematic sigma has the spec as its prior, and it already over-covers the arms better than the
# spec at 1 sigma (the prior's pull): widening it too put tz / rz at 83-88 % within 1 sigma.
TAIL_SOURCES = ("pixel", "robot_rotation", "robot_translation")
ROBOT_SIGMA_FLOOR_M = 0.01e-3


@dataclass(frozen=True)
class Corners:
    """All corners of the views in the adjustment, flattened."""

    view: NDArray[np.int64]  # (M,) index into motions for each corner
    points_target: NDArray[np.float64]  # (M, 3)
    pixels: NDArray[np.float64]  # (M, 2)

    def subset(self, keep: NDArray[np.bool_]) -> Corners:
        return Corners(self.view[keep], self.points_target[keep], self.pixels[keep])


@dataclass(frozen=True)
class Adjustment:
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    covariance: NDArray[np.float64]  # (G, G): w_X, v_X, w_Y, v_Y, then the free intrinsics (their units)
    residuals_px: NDArray[np.float64]  # (M, 2) at the solution, every corner (dropped ones included)
    kept: NDArray[np.bool_]  # (M,) corners used (False: a gross corner error)
    robot_corrections: NDArray[np.float64]  # (n, 6) per view: rotation (rad), translation (m) of its TCP pose
    robot_normalised: NDArray[np.float64]  # (n,) RMS of each view's correction in robot sigmas
    camera: CameraModel  # the intrinsics after the adjustment (the nominal ones when none is free)
    intrinsics: tuple[str, ...]  # the free intrinsics, in the covariance's order after the 12
    prior_sigma: dict[str, float]  # their prior sigmas (the covariance's units)
    sigma_px: float  # the pixel sigma the data support
    robot_sigma: tuple[float, float]  # the robot pose sigma (m, rad) the data support
    variance_factor: float  # a posteriori s0^2 of the final whitened residuals (about 1)
    kinematic_sigma: tuple[float, float] | None = None  # the arm's length (m) and offset (rad) sigma
    kinematic_error: KinematicError | None = None  # the arm's estimated errors (the inseparable ones stay 0)
    # the 12 pose parameters' variances (before the tail factors) by source, each source's degrees of
    # freedom (inf: a stated prior), and the factors applied to their sigma (see _tail_factors)
    variance_parts: dict[str, NDArray[np.float64]] = dataclasses.field(default_factory=dict)
    variance_dof: dict[str, float] = dataclasses.field(default_factory=dict)
    tail_factors: NDArray[np.float64] = dataclasses.field(default_factory=lambda: np.ones(12))


def project(points_camera: NDArray[Any], camera: CameraModel) -> NDArray[Any]:
    """Pinhole projection with OpenCV's distortion (k1, k2, p1, p2, k3) of (N, 3) camera points."""
    k1, k2, p1, p2, k3 = camera.distortion
    z = points_camera[:, 2]
    x = points_camera[:, 0] / z
    y = points_camera[:, 1] / z
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.column_stack([camera.fx * xd + camera.cx, camera.fy * yd + camera.cy])


def perturb(transform: NDArray[Any], delta: NDArray[Any]) -> NDArray[Any]:
    """transform with its rotation turned by rotvec delta[:3] (own axes) and moved by delta[3:]."""
    return make_transform(transform[:3, :3] @ rotvec_to_matrix(delta[:3]), transform[:3, 3] + delta[3:])


def with_intrinsics(camera: CameraModel, values: dict[str, float]) -> CameraModel:
    """camera with some of fx, fy, cx, cy, k1, k2 replaced."""
    distortion = list(camera.distortion)
    for name, index in (("k1", 0), ("k2", 1)):
        if name in values:
            distortion[index] = values[name]
    pinhole = {k: v for k, v in values.items() if k in ("fx", "fy", "cx", "cy")}
    return dataclasses.replace(camera, distortion=tuple(distortion), **pinhole)  # type: ignore[arg-type]


def intrinsic_value(camera: CameraModel, name: str) -> float:
    if name in ("k1", "k2"):
        return float(camera.distortion[0 if name == "k1" else 1])
    return float(getattr(camera, name))


class _Problem:
    """Whitened residuals: corner pixels / sigma_px, then the robot-pose corrections / their sigma,
    then the intrinsics' prior rows (the parameters themselves, in prior-sigma units)."""

    def __init__(
        self,
        x0: NDArray[Any],
        y0: NDArray[Any],
        tcp_in_base: NDArray[Any],
        mount: str,
        corners: Corners,
        camera: CameraModel,
        sigma_px: float,
        robot_sigma: tuple[float, float],
        intrinsics_sigma: dict[str, float],
        kinematics: RobotKinematics | None = None,
    ):
        self.x0, self.y0 = x0, y0
        self.kinematics = kinematics
        self._flange: tuple[bytes, NDArray[Any]] | None = None  # the last kinematic errors' flange poses
        self.tcp = tcp_in_base  # (n, 4, 4)
        self.mount = mount
        self.corners = corners
        self.camera = camera
        self.sigma_px = sigma_px
        self.n = len(tcp_in_base)
        self.set_robot_sigma(robot_sigma)
        self.free = tuple(k for k in INTRINSICS if intrinsics_sigma.get(k, 0.0) > 0)
        self.free_sigma = np.array([intrinsics_sigma[k] for k in self.free])
        self.free_nominal = np.array([intrinsic_value(camera, k) for k in self.free])
        self.k0 = 12 + len(self.free)  # first kinematic parameter
        self.g = self.k0 + (0 if kinematics is None else kinematics.count)
        self.homogeneous = np.column_stack([corners.points_target, np.ones(len(corners.view))])

    def set_robot_sigma(self, robot_sigma: tuple[float, float]) -> None:
        self.robot_sigma = robot_sigma
        self.prior_scale = np.tile(np.r_[[robot_sigma[1]] * 3, [robot_sigma[0]] * 3], self.n)

    def transforms(self, params: NDArray[Any]) -> tuple[NDArray[Any], NDArray[Any]]:
        return perturb(self.x0, params[:6]), perturb(self.y0, params[6:12])

    def camera_of(self, params: NDArray[Any]) -> CameraModel:
        if not self.free:
            return self.camera
        values = self.free_nominal + self.free_sigma * params[12 : self.k0]
        return with_intrinsics(self.camera, dict(zip(self.free, values.tolist(), strict=True)))

    def motions(self, corrections: NDArray[Any], kinematic: NDArray[Any] | None = None) -> NDArray[Any]:
        """B_i of the corrected TCP poses: tcp^-1 eye_in_hand, tcp eye_to_hand."""
        corrections = corrections.reshape(self.n, 6)
        rotations = _rotations(corrections[:, :3])
        base = self.tcp if kinematic is None or self.kinematics is None else self._flange_poses(kinematic)
        tcp = base.copy()
        tcp[:, :3, :3] = base[:, :3, :3] @ rotations
        tcp[:, :3, 3] += corrections[:, 3:]
        if self.mount == "eye_in_hand":
            inverse = np.zeros_like(tcp)
            rotation_t = np.transpose(tcp[:, :3, :3], (0, 2, 1))
            inverse[:, :3, :3] = rotation_t
            inverse[:, :3, 3] = -np.einsum("nij,nj->ni", rotation_t, tcp[:, :3, 3])
            inverse[:, 3, 3] = 1.0
            return inverse
        return tcp

    def _flange_poses(self, kinematic: NDArray[Any]) -> NDArray[Any]:
        """The flange poses of these kinematic errors, kept for the next call: a Jacobian's other
        columns and the line search's corrections leave them unchanged (forward kinematics is most of
        an evaluation's time)."""
        assert self.kinematics is not None
        key = np.ascontiguousarray(kinematic, float).tobytes()
        if self._flange is None or self._flange[0] != key:
            self._flange = (key, self.kinematics.poses(kinematic))
        return self._flange[1]

    def pixel_residuals(self, params: NDArray[Any], corners: Corners | None = None) -> NDArray[Any]:
        """(M, 2) reprojection errors in pixels (of these corners; default the problem's)."""
        if corners is None:
            corners, homogeneous = self.corners, self.homogeneous
        else:
            homogeneous = np.column_stack([corners.points_target, np.ones(len(corners.view))])
        x, y = self.transforms(params)
        kinematic = None if self.kinematics is None else params[self.k0 : self.g]
        target_in_camera = invert_transform(x) @ self.motions(params[self.g :], kinematic) @ y  # (n, 4, 4)
        per_corner = target_in_camera[corners.view]  # (M, 4, 4)
        points_camera = np.einsum("mij,mj->mi", per_corner[:, :3, :], homogeneous)
        return project(points_camera, self.camera_of(params)) - corners.pixels

    def pixel_rows(self, params: NDArray[Any]) -> NDArray[Any]:
        """Whitened pixel residuals, (2 M,)."""
        return self.pixel_residuals(params).ravel() / self.sigma_px

    def prior_rows(self, params: NDArray[Any]) -> NDArray[Any]:
        """Whitened prior residuals: intrinsics and kinematics (already in sigma units), then the robot poses."""
        return np.concatenate([params[12 : self.g], params[self.g :] / self.prior_scale])

    def jacobian_blocks(self, params: NDArray[Any], base: NDArray[Any]) -> tuple[NDArray[Any], NDArray[Any]]:
        """Forward-difference Jacobian of the pixel rows: (2 M, G) for the globals, and (2 M, 6) for each
        row's own view correction. The 6 n corrections take only 6 evaluations: view i's corners
        depend on correction i alone, so all views are perturbed at once. The kinematic errors act
        only through each view's flange pose: their columns are the correction columns times the
        pose's derivative (forward kinematics, no projection)."""
        step = 1e-7
        glob = np.empty((len(base), self.g))
        for k in range(self.k0):
            shifted = params.copy()
            shifted[k] += step
            glob[:, k] = (self.pixel_rows(shifted) - base) / step
        local = np.empty((len(base), 6))
        for k in range(6):
            shifted = params.copy()
            shifted[self.g + k :: 6] += step
            local[:, k] = (self.pixel_rows(shifted) - base) / step
        if self.kinematics is not None:
            pose_derivative = self._pose_derivative(params[self.k0 : self.g], step)  # (n, 6, K)
            rows = np.repeat(self.corners.view, 2)
            glob[:, self.k0 :] = np.einsum("rj,rjk->rk", local, pose_derivative[rows])
        return glob, local

    def _pose_derivative(self, u: NDArray[Any], step: float) -> NDArray[Any]:
        """d(view correction)/du: (n, 6, K), rotation about the flange's axes then base-frame translation."""
        assert self.kinematics is not None
        poses = self.kinematics.poses(u)
        derivative = np.empty((self.n, 6, len(u)))
        for k in range(len(u)):
            shifted = u.copy()
            shifted[k] += step
            moved = self.kinematics.poses(shifted)
            turn = np.transpose(poses[:, :3, :3], (0, 2, 1)) @ moved[:, :3, :3]
            derivative[:, 0, k] = (turn[:, 2, 1] - turn[:, 1, 2]) / (2 * step)
            derivative[:, 1, k] = (turn[:, 0, 2] - turn[:, 2, 0]) / (2 * step)
            derivative[:, 2, k] = (turn[:, 1, 0] - turn[:, 0, 1]) / (2 * step)
            derivative[:, 3:, k] = (moved[:, :3, 3] - poses[:, :3, 3]) / step
        return derivative


class _Normal:
    """The block-arrow normal equations of the problem: G global unknowns and 6 per view, reduced
    to G x G by the Schur complement (small batched 6 x 6 inverses, no large dense solve)."""

    def __init__(
        self,
        problem: _Problem,
        params: NDArray[Any],
        pixel: NDArray[Any],
        weights: NDArray[Any],
    ):
        g = problem.g
        glob, local = problem.jacobian_blocks(params, pixel)
        wg = glob * weights[:, None]
        wl = local * weights[:, None]
        self.n_gg = np.einsum("ri,rj->ij", glob, wg)  # einsum: no threaded BLAS for these thin products
        self.n_gg[np.arange(12, g), np.arange(12, g)] += 1.0  # intrinsics' priors (sigma units)
        self.prior = 1.0 / problem.prior_scale.reshape(-1, 6) ** 2
        # rows of view i: 2 per corner, the corners grouped by view
        bounds = 2 * np.searchsorted(problem.corners.view, np.arange(problem.n + 1))
        pairs = list(itertools.pairwise(bounds.tolist()))
        self.n_gv = np.stack([np.einsum("ri,rj->ij", wg[a:b], local[a:b]) for a, b in pairs])
        self.n_vv = np.stack([np.einsum("ri,rj->ij", wl[a:b], local[a:b]) for a, b in pairs])
        self.n_vv[:, np.arange(6), np.arange(6)] += self.prior
        self.g_g = np.einsum("ri,r->i", wg, pixel)
        self.g_g[12:g] += params[12:g]
        g_v = np.stack([np.einsum("ri,r->i", wl[a:b], pixel[a:b]) for a, b in pairs])
        self.g_v = g_v + params[g:].reshape(-1, 6) * self.prior

    def step(self, damping: float) -> NDArray[Any]:
        n_gg = self.n_gg + damping * np.diag(np.diag(self.n_gg))
        n_vv = self.n_vv + damping * np.einsum("nii->ni", self.n_vv)[:, :, None] * np.eye(6)
        inv_vv = np.linalg.inv(n_vv)
        coupling = np.einsum("nij,njk->nik", self.n_gv, inv_vv)  # N_gv N_vv^-1
        schur = n_gg - np.einsum("nij,nkj->ik", coupling, self.n_gv)
        rhs = -self.g_g + np.einsum("nij,nj->i", coupling, self.g_v)
        step_g = _solve_small(schur, rhs)
        step_v = -np.einsum("nij,nj->ni", inv_vv, self.g_v + np.einsum("nji,j->ni", self.n_gv, step_g))
        return np.concatenate([step_g, step_v.ravel()])

    def inverse_blocks(self) -> tuple[NDArray[Any], NDArray[Any]]:
        """[N^-1] for the globals (G, G) and the diagonal of each view's (6, 6) block, (n, 6)."""
        inv_vv = np.linalg.inv(self.n_vv)
        coupling = np.einsum("nij,njk->nik", self.n_gv, inv_vv)  # (n, G, 6)
        cov_g = _solve_small(
            self.n_gg - np.einsum("nij,nkj->ik", coupling, self.n_gv),
            np.eye(len(self.n_gg)),
        )
        diag_v = np.einsum("nii->ni", inv_vv) + np.einsum("nij,ik,nkj->nj", coupling, cov_g, coupling)
        return cov_g, diag_v


def _rotations(rotvecs: NDArray[Any]) -> NDArray[Any]:
    """(n, 3, 3) rotation matrices of (n, 3) rotation vectors (Rodrigues, batched)."""
    angle = np.linalg.norm(rotvecs, axis=1)
    safe = np.where(angle > 1e-12, angle, 1.0)
    k = rotvecs / safe[:, None]
    cross = np.zeros((len(rotvecs), 3, 3))
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    cross = cross - np.transpose(cross, (0, 2, 1))
    sin = np.where(angle > 1e-12, np.sin(angle), angle)[:, None, None]
    cos1 = np.where(angle > 1e-12, 1.0 - np.cos(angle), 0.5 * angle**2)[:, None, None]
    return np.asarray(np.eye(3) + sin * cross + cos1 * (cross @ cross), float)


def _solve_small(matrix: NDArray[Any], rhs: NDArray[Any]) -> NDArray[Any]:
    """Cholesky solve of a small SPD system (scipy's LAPACK call, no threaded BLAS round trips).

    A system that is not positive definite means the data cannot fix the parameters (e.g. a target
    whose size in target.json is far from the printed one): CalibrationError, not a LinAlgError."""
    from scipy.linalg import LinAlgError, cho_factor, cho_solve

    try:
        return np.asarray(cho_solve(cho_factor(matrix), rhs))
    except LinAlgError:
        raise CalibrationError(
            "the bundle adjustment is singular: the views do not determine the calibration "
            "(check target.json's size against the printed target, and that the views differ in rotation)"
        ) from None


def _levenberg_marquardt(
    problem: _Problem,
    start: NDArray[Any],
    robust_scale: float | None,
    iterations: int = 30,
) -> tuple[NDArray[Any], NDArray[Any]]:
    """Levenberg-Marquardt on the reduced normal equations. With robust_scale: iteratively
    reweighted least squares with soft-L1 weights w = 1 / sqrt(1 + (r / c)^2) on the pixel rows."""
    params = start.copy()

    def weights(pixel: NDArray[Any]) -> NDArray[Any]:
        if robust_scale is None:
            return np.ones(len(pixel))
        return np.asarray(1.0 / np.sqrt(1.0 + (pixel / robust_scale) ** 2))

    def cost(params: NDArray[Any], pixel: NDArray[Any]) -> float:
        prior = problem.prior_rows(params)
        if robust_scale is None:
            return float(pixel @ pixel + prior @ prior)
        return float(2 * robust_scale**2 * np.sum(np.sqrt(1.0 + (pixel / robust_scale) ** 2) - 1.0) + prior @ prior)

    pixel = problem.pixel_rows(params)
    current = cost(params, pixel)
    damping = 1e-4
    for _ in range(iterations):
        normal = _Normal(problem, params, pixel, weights(pixel))
        improved = False
        for _ in range(10):
            step = normal.step(damping)
            trial = params + step
            trial_pixel = problem.pixel_rows(trial)
            trial_cost = cost(trial, trial_pixel)
            if trial_cost < current:
                improved = True
                break
            damping *= 10.0
        if not improved:
            break
        relative = (current - trial_cost) / max(current, 1e-300)
        params, pixel, current = trial, trial_pixel, trial_cost
        damping = max(damping / 10.0, 1e-9)
        if relative < 1e-12:
            break
    return params, pixel


def _variance_factors(
    problem: _Problem, params: NDArray[Any], cov_g: NDArray[Any], diag_v: NDArray[Any], prior: NDArray[Any]
) -> tuple[float, float, float]:
    """(pixel, robot rotation, robot translation) variance factors v^T P v / r (Foerstner's estimate)."""
    g = problem.g
    robot_rows = (params[g:] / problem.prior_scale).reshape(-1, 6)
    redundancy = 1.0 - diag_v * prior  # (n, 6)
    intrinsics_redundancy = float(np.sum(1.0 - np.diag(cov_g)[12:]))  # kinematic priors too
    total = 2 * len(problem.corners.view) - 12
    pixel_redundancy = total - float(redundancy.sum()) - intrinsics_redundancy
    pixel = problem.pixel_rows(params)
    pixel_factor = float(pixel @ pixel) / max(pixel_redundancy, 1.0)
    rot = float(np.sum(robot_rows[:, :3] ** 2)) / max(float(redundancy[:, :3].sum()), 0.5)
    tra = float(np.sum(robot_rows[:, 3:] ** 2)) / max(float(redundancy[:, 3:].sum()), 0.5)
    return pixel_factor, rot, tra


def _robust_pass(problem: _Problem, params: NDArray[Any]) -> tuple[NDArray[Any], NDArray[Any]]:
    """The soft-L1 pass, and the solution its corners are judged by: at the robot pose sigma the views
    show, not the repeatability the adjustment starts from. Poses that disagree with their images (read
    while moving, an arm off its model without the robot model) would otherwise leave each view's misfit
    in its corners' residuals, and the gross-corner test would drop good corners. After each pass the
    pose sigma is rescaled by the median view's variance factor (robust: a view with a wrong or swapped
    pose keeps its large correction, and its corners their residuals), at most ROBUST_GROWTH_MAX per
    pass. Returns (the first pass's solution, the start of the plain passes; the judging one); the
    problem keeps its robot sigma."""
    start = problem.robot_sigma
    first = judged = params
    for round_ in range(ROBUST_ROUNDS):
        judged, pixel = _levenberg_marquardt(problem, judged, robust_scale=ROBUST_SCALE)
        if round_ == 0:
            first = judged
        robust_weights = 1.0 / np.sqrt(1.0 + (pixel / ROBUST_SCALE) ** 2)
        normal = _Normal(problem, judged, pixel, robust_weights)
        _, diag_v = normal.inverse_blocks()
        rows = (judged[problem.g :] / problem.prior_scale).reshape(-1, 6) ** 2
        redundancy = np.clip(1.0 - diag_v * normal.prior, 0.05, 1.0)
        factors = []
        for part in (slice(3, 6), slice(0, 3)):  # translation, rotation
            per_view = rows[:, part].sum(axis=1) / redundancy[:, part].sum(axis=1)
            factors.append(float(np.median(per_view)) / CHI2_3_MEDIAN_OVER_3)
        if all(ROBUST_SETTLED[0] < f < ROBUST_SETTLED[1] for f in factors) or round_ == ROBUST_ROUNDS - 1:
            break
        growth = np.sqrt(np.minimum(factors, ROBUST_GROWTH_MAX**2))
        problem.set_robot_sigma(
            (
                float(np.clip(problem.robot_sigma[0] * growth[0], ROBOT_SIGMA_FLOOR_M, ROBUST_ROBOT_SIGMA_MAX[0])),
                float(np.clip(problem.robot_sigma[1] * growth[1], ROBOT_SIGMA_FLOOR_M, ROBUST_ROBOT_SIGMA_MAX[1])),
            )
        )
    problem.set_robot_sigma(start)
    return first, judged


def _variance_parts(
    problem: _Problem, normal: _Normal, cov_g: NDArray[Any], diag_v: NDArray[Any]
) -> tuple[dict[str, NDArray[np.float64]], dict[str, float]]:
    """The diagonal of the 12 pose parameters' covariance split by the source of the information
    (N^-1 = sum_g N^-1 N_g N^-1 for N = sum_g N_g), and each source's degrees of freedom: the corner
    pixels and the robot poses' rotations and translations have the sigma the data support (their
    redundancy), the arm's lengths and offsets theirs (the prior's KINEMATIC_PRIOR_DOF and the views'),
    the intrinsics' priors are stated (inf)."""
    g, n = problem.g, problem.n
    size = g + 6 * n
    full = np.zeros((size, size))
    full[:g, :g] = normal.n_gg
    for i in range(n):
        block = slice(g + 6 * i, g + 6 * i + 6)
        full[:g, block] = normal.n_gv[i]
        full[block, :g] = normal.n_gv[i].T
        full[block, block] = normal.n_vv[i]
    columns = np.linalg.solve(full, np.eye(size)[:, :12])  # (size, 12): N^-1's first 12 columns
    squared = columns**2

    def share(index: NDArray[Any] | slice, weight: NDArray[Any] | float = 1.0) -> NDArray[np.float64]:
        return np.asarray(np.sum(squared[index] * np.reshape(weight, (-1, 1)), axis=0), float)

    robot_weight = normal.prior.ravel()  # (6 n,): rotation then translation of each view, 1 / sigma^2
    views = np.arange(g, size).reshape(n, 6)
    parts = {
        "robot_rotation": share(views[:, :3].ravel(), robot_weight.reshape(n, 6)[:, :3].ravel()),
        "robot_translation": share(views[:, 3:].ravel(), robot_weight.reshape(n, 6)[:, 3:].ravel()),
        "intrinsics": share(slice(12, problem.k0)),
    }
    redundancy = 1.0 - diag_v * normal.prior
    dof = {
        "robot_rotation": float(redundancy[:, :3].sum()),
        "robot_translation": float(redundancy[:, 3:].sum()),
        "intrinsics": np.inf,
    }
    if problem.kinematics is not None:
        robot = problem.kinematics
        kinematic = np.arange(problem.k0, g)
        kinematic_share = 1.0 - np.diag(cov_g)[problem.k0 : g]
        inseparable = np.zeros(robot.count, bool)
        inseparable[list(INSEPARABLE)] = True
        for group, part in (("length", slice(0, 6)), ("offset", slice(6, 12))):
            mask = np.zeros(robot.count, bool)
            mask[part] = True
            parts[f"kinematic_{group}"] = share(kinematic[mask & ~inseparable])
            parts[f"inseparable_{group}"] = share(kinematic[mask & inseparable])
            used = mask & ~inseparable
            dof[f"kinematic_{group}"] = dof[f"inseparable_{group}"] = KINEMATIC_PRIOR_DOF + float(
                np.clip(kinematic_share[used], 0.0, 1.0).sum()
            )
    total = np.asarray(columns[:12, :12].diagonal(), float)
    parts["pixel"] = np.clip(total - sum(parts.values()), 0.0, None)
    pixel_rows = 2 * len(problem.corners.view) - 12
    dof["pixel"] = max(1.0, pixel_rows - float(redundancy.sum()) - float(np.sum(1.0 - np.diag(cov_g)[12:])))
    return parts, dof


def _tail_factors(parts: dict[str, NDArray[np.float64]], dof: dict[str, float]) -> NDArray[np.float64]:
    """Per pose parameter, the factor on its sigma that makes 3 sigma the interval a Gaussian's 3 sigma
    is (99.73 %) although the variance is partly estimated: a variance made of parts estimated with
    nu_g degrees of freedom is Student-t distributed with Satterthwaite's nu = (sum v_g)^2 / sum v_g^2 /
    nu_g (the robot poses' sigma rests on ~10 of them with 20 views: its 3 sigma would hold ~98.7 %)."""
    from scipy.stats import norm, t

    total = sum(parts.values())
    spread = sum(v**2 / dof[k] for k, v in parts.items() if k in TAIL_SOURCES)
    nu = np.where(spread > 0, total**2 / np.maximum(spread, 1e-300), np.inf)
    quantile = float(norm.ppf(TAIL_PROBABILITY))
    factors = np.where(np.isfinite(nu), t.ppf(TAIL_PROBABILITY, np.clip(nu, 1.0, None)) / quantile, 1.0)
    return np.asarray(np.maximum(factors, 1.0), float)


def _kinematic_sigma(problem: _Problem, params: NDArray[Any], cov_g: NDArray[Any]) -> tuple[float, float]:
    """The arm's length and offset sigma: the spec's (the prior's, KINEMATIC_PRIOR_DOF observations)
    pooled with the parameters the views determine (their squared estimates over their redundancy)."""
    assert problem.kinematics is not None
    robot = problem.kinematics
    u = params[problem.k0 : problem.g]
    share = 1.0 - np.diag(cov_g)[problem.k0 : problem.g]  # redundancy of each prior row
    sigmas = []
    values = u * robot.sigmas()
    separable = np.ones(robot.count, bool)
    separable[list(INSEPARABLE)] = False
    for group, spec in enumerate((LENGTH_SIGMA_M, OFFSET_SIGMA_RAD)):
        part = np.zeros(robot.count, bool)
        part[6 * group : 6 * group + 6] = True
        part &= separable  # the inseparable ones have no redundancy: their estimates are the prior's zero
        squares = float(np.sum(values[part] ** 2))
        redundancy = float(np.clip(share[part], 0.0, 1.0).sum())
        pooled = np.sqrt((KINEMATIC_PRIOR_DOF * spec**2 + squares) / (KINEMATIC_PRIOR_DOF + redundancy))
        sigmas.append(min(float(pooled), KINEMATIC_SIGMA_MAX_FACTOR * spec))
    return sigmas[0], sigmas[1]


def _set_kinematic_sigma(problem: _Problem, params: NDArray[Any], sigma: tuple[float, float]) -> NDArray[Any]:
    """problem's kinematic prior set to sigma; returns params in the new units (the same errors)."""
    assert problem.kinematics is not None
    old = problem.kinematics
    params = params.copy()
    new = old.with_sigma(*sigma)
    params[problem.k0 : problem.g] *= old.sigmas() / new.sigmas()
    problem.kinematics = new
    problem._flange = None
    return params


def adjust(
    x0: NDArray[Any],
    y0: NDArray[Any],
    tcp_in_base: list[NDArray[Any]],
    mount: str,
    corners: Corners,
    camera: CameraModel,
    sigma_px: float,
    robot_sigma: tuple[float, float],
    intrinsics_sigma: dict[str, float] | None = None,
    robust: bool = True,
    estimate_variances: bool = True,
    robot: RobotKinematics | None = None,
) -> Adjustment:
    """Minimise the reprojection error over X, Y, the robot's pose errors and the free intrinsics:
    a robust (soft-L1) pass at 3 sigma, gross corner errors dropped, then plain passes that
    estimate the pixel and robot sigmas (see the module doc) and give the covariance."""
    if np.any(np.diff(corners.view) < 0):
        raise ValueError("corners must be grouped by view")
    intrinsics_sigma = intrinsics_sigma or {}
    tcp = np.asarray(tcp_in_base)
    problem = _Problem(
        x0,
        y0,
        tcp,
        mount,
        corners,
        camera,
        sigma_px,
        robot_sigma,
        intrinsics_sigma,
        robot,
    )
    params = np.zeros(problem.g + 6 * problem.n)
    kept = np.ones(len(corners.view), bool)
    if robust:
        params, judged = _robust_pass(problem, params)
        residuals = problem.pixel_residuals(judged)
        scale = 1.4826 * float(np.median(np.abs(residuals - np.median(residuals, axis=0))))
        limit = max(CORNER_OUTLIER_FLOOR_PX, CORNER_OUTLIER_K * scale)
        kept = np.all(np.abs(residuals) <= limit, axis=1)
        if not kept.all():
            problem = _Problem(
                x0,
                y0,
                tcp,
                mount,
                corners.subset(kept),
                camera,
                sigma_px,
                robot_sigma,
                intrinsics_sigma,
                robot,
            )
    for _ in range(VCE_ROUNDS if estimate_variances else 1):
        # a few steps per round: the weights change little between rounds, the last pass converges
        params, pixel = _levenberg_marquardt(problem, params, robust_scale=None, iterations=3)
        normal = _Normal(problem, params, pixel, np.ones(len(pixel)))
        if not estimate_variances:
            break
        cov_g, diag_v = normal.inverse_blocks()
        pixel_factor, rot_factor, tra_factor = _variance_factors(problem, params, cov_g, diag_v, normal.prior)
        settled = True
        if problem.kinematics is not None:
            old = (problem.kinematics.length_sigma_m, problem.kinematics.offset_sigma_rad)
            new = _kinematic_sigma(problem, params, cov_g)
            settled = abs(new[0] / old[0] - 1.0) < 0.025 and abs(new[1] / old[1] - 1.0) < 0.025
            params = _set_kinematic_sigma(problem, params, new)
        if settled and abs(pixel_factor - 1.0) < 0.02 and abs(rot_factor - 1.0) < 0.05 and abs(tra_factor - 1.0) < 0.05:
            break
        problem.sigma_px = max(PIXEL_SIGMA_FLOOR, problem.sigma_px * np.sqrt(pixel_factor))
        problem.set_robot_sigma(
            (
                max(ROBOT_SIGMA_FLOOR_M, problem.robot_sigma[0] * np.sqrt(tra_factor)),
                max(ROBOT_SIGMA_FLOOR_M, problem.robot_sigma[1] * np.sqrt(rot_factor)),
            )
        )
    params, pixel = _levenberg_marquardt(problem, params, robust_scale=None)
    normal = _Normal(problem, params, pixel, np.ones(len(pixel)))
    residuals = np.r_[pixel, problem.prior_rows(params)]
    dof = max(1, 2 * len(problem.corners.view) - 12)
    variance_factor = float(residuals @ residuals / dof)
    cov_g, diag_v = normal.inverse_blocks()
    covariance = cov_g * max(1.0, variance_factor)
    parts, part_dof = _variance_parts(problem, normal, cov_g, diag_v)
    parts = {k: v * max(1.0, variance_factor) for k, v in parts.items()}
    tail = _tail_factors(parts, part_dof)
    covariance[:12, :12] *= np.outer(tail, tail)
    x, y = problem.transforms(params)
    corrections = params[problem.g :].reshape(-1, 6)
    normalised = np.sqrt(np.mean((params[problem.g :] / problem.prior_scale).reshape(-1, 6) ** 2, axis=1))
    full = _Problem(
        x0,
        y0,
        tcp,
        mount,
        corners,
        camera,
        problem.sigma_px,
        problem.robot_sigma,
        intrinsics_sigma,
        problem.kinematics,
    )
    kinematic_sigma = (
        None if problem.kinematics is None else (problem.kinematics.length_sigma_m, problem.kinematics.offset_sigma_rad)
    )
    return Adjustment(
        x,
        y,
        covariance,
        full.pixel_residuals(params),
        kept,
        corrections,
        normalised,
        problem.camera_of(params),
        problem.free,
        dict(intrinsics_sigma),
        problem.sigma_px,
        problem.robot_sigma,
        variance_factor,
        kinematic_sigma,
        None if problem.kinematics is None else problem.kinematics.error(params[problem.k0 : problem.g]),
        parts,
        part_dof,
        tail,
    )
