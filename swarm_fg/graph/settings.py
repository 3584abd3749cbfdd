"""Settings of the factor-graph estimators (batch LM and live iSAM2): small frozen groups.

:class:`EstimatorSettings` aggregates one group per job, and each collaborator takes only its
own group:

========================  =====================================================================
``noise``                 :class:`NoiseSettings`: range/bearing measurement noise and its kernel
``odometry``              :class:`OdometrySettings`: keyframes and odometry-factor noise
``detections``            :class:`DetectionSettings`: how a detection becomes a factor
``placement``             :class:`PlacementSettings`: gauge, first robots, joining robots
``isam2``                 :class:`ISAM2Settings`: the live smoother (fixed lag, relinearization)
``batch``                 :class:`BatchSettings`: batch Levenberg-Marquardt
``selfcal``               :class:`SelfCalSettings`: range and odometry scale self-calibration
``association``           :class:`AssociationSettings`: identity of shared-bin detections
========================  =====================================================================

SI units throughout. Every default traces to the paper (Miller & Wallace: sigma_dist = 15 cm,
sigma_angle = 0.15 rad, ~1 Hz scans), the hardware notes or a calibration run re-measured by
``benchmarks/bench_accuracy.py``; why each default is what it is, with the measurements, is in
``docs/design-notes.md`` ("Estimator settings").

**Flat names.** A field keeps one name across the groups (``sigma_range_m`` is
``noise.sigma_range_m``), except the association mode: flat ``association`` is
``association.mode``. Those flat names are what TOML files (``[estimator]``, a calibration's
``[noise]``), run configs (``params["estimator_defaults"]``), sweeps and the CLI use:
``EstimatorSettings(sigma_range_m=0.1)``, :meth:`EstimatorSettings.with_overrides`,
:meth:`EstimatorSettings.to_flat`. Grouped tables (``{"noise": {"sigma_range_m": 0.1}}``) are
turned into flat names by :func:`flatten_groups`.

Why one module of ~540 lines: every estimator setting, with its unit, default and one-line why,
in one place a user reads; the groups are small, the docstrings are most of it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal, get_args

from ..core.errors import ConfigError
from ..core.validate import MIN_SIGMA, check_numeric_fields

__all__ = [
    "EstimatorSettings",
    "NoiseSettings",
    "OdometrySettings",
    "DetectionSettings",
    "PlacementSettings",
    "ISAM2Settings",
    "BatchSettings",
    "SelfCalSettings",
    "AssociationSettings",
    "GROUPS",
    "flatten_groups",
    "RobustKernel",
    "Timing",
    "DetectionForm",
    "LandmarkModel",
    "Initializer",
    "BatchInit",
    "RangeScaleModel",
    "AssociationMode",
    "ROBUST_KERNELS",
    "TIMING_MODES",
    "BATCH_INITS",
    "DETECTION_FACTORS",
    "INITIALIZERS",
    "LANDMARK_MODELS",
    "RANGE_SCALE_MODELS",
    "ASSOCIATION_MODES",
]

RobustKernel = Literal["huber", "cauchy", "gemanmcclure", "tukey", "none"]
Timing = Literal["per_detection", "snap"]
DetectionForm = Literal["keyframe", "compact", "auxiliary", "custom"]
LandmarkModel = Literal["auto", "variable", "constant"]
Initializer = Literal["placement", "direct"]
BatchInit = Literal["dead_reckoning", "live"]
RangeScaleModel = Literal["receiver", "receiver_beacon"]
AssociationMode = Literal["given", "gated", "max_mixture"]

ROBUST_KERNELS = get_args(RobustKernel)
TIMING_MODES = get_args(Timing)
DETECTION_FACTORS = get_args(DetectionForm)
LANDMARK_MODELS = get_args(LandmarkModel)
INITIALIZERS = get_args(Initializer)
BATCH_INITS = get_args(BatchInit)
RANGE_SCALE_MODELS = get_args(RangeScaleModel)
ASSOCIATION_MODES = get_args(AssociationMode)


def _choice(obj: Any, name: str, allowed: tuple[str, ...], label: str | None = None) -> None:
    value = getattr(obj, name)
    if value not in allowed:
        raise ConfigError(f"{label or name} must be one of {allowed}, got {value!r}")


def _check(obj: Any, names: tuple[str, ...], ok, what: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if value is not None and not ok(value):
            raise ConfigError(f"{name} must be {what}, got {value!r}")


def _sigmas(obj: Any, *names: str) -> None:
    _check(obj, names, lambda x: x >= MIN_SIGMA, f">= {MIN_SIGMA:g}")


def _positive(obj: Any, *names: str) -> None:
    _check(obj, names, lambda x: x > 0, "> 0")


def _non_negative(obj: Any, *names: str) -> None:
    _check(obj, names, lambda x: x >= 0, ">= 0")


def _count(obj: Any, *names: str) -> None:
    _check(obj, names, lambda x: 1 <= x <= 1_000_000, "1..1000000")


@dataclass(frozen=True)
class NoiseSettings:
    """Range/bearing measurement noise and the robust kernel on those factors."""

    sigma_range_m: float = 0.15
    """1-sigma of a range measurement, m (paper: sigma_dist = 15 cm, outliers included)."""
    sigma_bearing_rad: float = 0.15
    """1-sigma of a bearing measurement, rad (paper: sigma_angle = 0.15 rad; also covers the
    sweep delay that ``timing="per_detection"`` models)."""
    sigma_range_per_m: float = 0.0
    """Extra range sigma per metre of range, m/m (0 for the swarm's IR sensor, > 0 for cameras)."""
    robust: RobustKernel = "cauchy"
    """Robust kernel on range/bearing factors: "huber", "cauchy", "gemanmcclure", "tukey" or "none"
    (Cauchy: chosen on benchmarks/results/kernel.md, design notes "Default robust kernel")."""
    huber_k: float = 2.385
    """Width of the robust kernel in whitened units (sigmas): Huber's threshold, the Cauchy or
    Geman-McClure scale, Tukey's cut-off (2.385: the Cauchy kernel's 95 % efficiency under
    Gaussian noise; Huber's is 1.345, Tukey's 4.685)."""
    range_correlation_time_s: float = 0.0
    """Time constant of the range errors' correlation between detections of one (observer,
    target) pair, s; 0 = white errors. A detection soon after its pair's previous one gets a
    larger sigma (:mod:`swarm_fg.graph.correlation`)."""
    range_correlated_share: float = 1.0
    """Share of the range error variance that is correlated with that time constant, in [0, 1]."""
    bearing_correlation_time_s: float = 0.0
    """The same for the bearing errors, s; 0 = white."""
    bearing_correlated_share: float = 1.0
    """Share of the bearing error variance that is correlated, in [0, 1]."""
    correlation_landmarks_only: bool = False
    """Apply that correlation model to detections of landmarks only (robot-to-robot detections
    stay white)."""
    covariance_scale: float = 1.0
    """Factor on every reported marginal covariance (live and batch) of a run estimated without
    anchors: a consistency calibration for what white-noise factors cannot describe (errors
    correlated in time), fitted on a calibration window (:mod:`swarm_fg.app.covcal`); 1 = the
    graph's own marginals. The estimate itself does not change."""
    covariance_scale_landmarks: float = 1.0
    """The same factor for a run estimated with anchors (landmark mode)."""

    def __post_init__(self) -> None:
        check_numeric_fields(self, error=ConfigError)
        _sigmas(self, "sigma_range_m", "sigma_bearing_rad")
        _non_negative(self, "sigma_range_per_m", "range_correlation_time_s", "bearing_correlation_time_s")
        for name in ("range_correlated_share", "bearing_correlated_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        _choice(self, "robust", ROBUST_KERNELS)
        _positive(
            self, "sigma_range_m", "sigma_bearing_rad", "huber_k", "covariance_scale", "covariance_scale_landmarks"
        )

    def covariance_scale_for(self, anchored: bool) -> float:
        """The reported-covariance factor of a run estimated with (``anchored``) or without anchors."""
        return self.covariance_scale_landmarks if anchored else self.covariance_scale

    def pair_correlation(self):
        """A fresh :class:`~swarm_fg.graph.correlation.PairCorrelation` of these settings."""
        from .correlation import PairCorrelation

        return PairCorrelation(
            self.range_correlation_time_s,
            self.range_correlated_share,
            self.bearing_correlation_time_s,
            self.bearing_correlated_share,
        )

    def sigmas(self, range_m: float) -> tuple[float, float]:
        """(range sigma m, bearing sigma rad) of a detection at ``range_m``."""
        return self.sigma_range_m + self.sigma_range_per_m * max(range_m, 0.0), self.sigma_bearing_rad


@dataclass(frozen=True)
class OdometrySettings:
    """Keyframes and the odometry factors between them (zero-order-hold integration)."""

    keyframe_interval_s: float = 1.0
    """Time between keyframes of a robot (one iSAM2 update per keyframe tick), s."""
    odom_sigma_per_sqrt_m: float = 0.0082
    """Translational noise growth: sigma (m) after 1 m of travel (random walk), m/sqrt(m); the
    Gaussian equivalent of the stepper robots' wheel slip, fitted on a calibration run."""
    odom_sigma_rad_per_sqrt_rad: float = 0.038
    """Heading noise growth with the angle turned: sigma (rad) after 1 rad of turning."""
    odom_sigma_rad_per_sqrt_m: float = 0.073
    """Heading noise growth with the distance travelled: sigma (rad) after 1 m."""
    odom_sigma_floor_m: float = 1e-3
    """Translational sigma floor of one keyframe-to-keyframe odometry factor, m (numerical: never singular)."""
    odom_sigma_floor_rad: float = 1e-3
    """Heading sigma floor of one keyframe-to-keyframe odometry factor, rad."""
    odom_sigma_per_sqrt_s_m: float = 0.0
    """Translational noise that grows with time alone (slip while standing), m/sqrt(s)."""
    odom_robust: RobustKernel = "huber"
    """Robust kernel on odometry factors against wheel slip (the names of ``NoiseSettings.robust``)."""
    odom_huber_k: float = 3.0
    """Threshold of the odometry robust kernel, whitened units."""
    max_extrapolation_s: float = 1.5
    """How long a robot's last twist is held after its last odometry message before its pose is
    unknown (later detections are dropped and counted), s."""
    gap_sigma_m_per_s: float = 0.05
    """Extra translational sigma per second of an odometry gap longer than ``max_extrapolation_s``, m/s."""
    gap_sigma_rad_per_s: float = 0.1
    """Extra heading sigma per second of an odometry gap, rad/s."""
    blind_sigma_m_per_sqrt_s: float = 0.05
    """Translational noise of a blind odometry sample (a legacy robot whose motion the host cannot
    know): sigma (m) after 1 s of it, a random walk, m/sqrt(s); about the everyday speed of such a
    robot (DRIVE 150 = 0.06 m/s) over one keyframe interval (chosen in docs/design-notes.md,
    "Motion the host cannot know")."""
    blind_sigma_rad_per_sqrt_s: float = 0.3
    """Heading noise of a blind odometry sample: sigma (rad) after 1 s of it, rad/sqrt(s)."""
    presumed_sigma_m_per_sqrt_s: float = 0.02
    """Translational noise of a presumed odometry sample (a legacy robot taken as stopped that this
    session has not commanded: it may run an earlier program), m/sqrt(s), a random walk; milder
    than the blind one, and loose enough that the estimate of such a robot follows its detections
    when it moves (the motion watch's shift rule sees it) (chosen in docs/design-notes.md, "Motion
    the host cannot know")."""
    presumed_sigma_rad_per_sqrt_s: float = 0.0
    """Heading noise of a presumed odometry sample, rad/sqrt(s) (none: it cost still robots accuracy
    and hid the ghost from the watch's outlier rule)."""

    def __post_init__(self) -> None:
        check_numeric_fields(self, error=ConfigError)
        _sigmas(self, "odom_sigma_floor_m", "odom_sigma_floor_rad")
        _non_negative(
            self,
            "odom_sigma_per_sqrt_m",
            "odom_sigma_rad_per_sqrt_rad",
            "odom_sigma_rad_per_sqrt_m",
            "odom_sigma_per_sqrt_s_m",
            "gap_sigma_m_per_s",
            "gap_sigma_rad_per_s",
            "blind_sigma_m_per_sqrt_s",
            "blind_sigma_rad_per_sqrt_s",
            "presumed_sigma_m_per_sqrt_s",
            "presumed_sigma_rad_per_sqrt_s",
        )
        _choice(self, "odom_robust", ROBUST_KERNELS)
        _positive(
            self,
            "keyframe_interval_s",
            "odom_huber_k",
            "odom_sigma_floor_m",
            "odom_sigma_floor_rad",
            "max_extrapolation_s",
        )

    def noise_params(self):
        """These settings as the odometry integrator's :class:`~swarm_fg.graph.odometry.OdometryNoiseParams`."""
        from .odometry import OdometryNoiseParams

        return OdometryNoiseParams(
            self.odom_sigma_per_sqrt_m,
            self.odom_sigma_rad_per_sqrt_rad,
            self.odom_sigma_rad_per_sqrt_m,
            self.odom_sigma_per_sqrt_s_m,
            self.odom_sigma_floor_m,
            self.odom_sigma_floor_rad,
            self.blind_sigma_m_per_sqrt_s,
            self.blind_sigma_rad_per_sqrt_s,
            self.presumed_sigma_m_per_sqrt_s,
            self.presumed_sigma_rad_per_sqrt_s,
        )


@dataclass(frozen=True)
class DetectionSettings:
    """How a detection becomes a factor (:mod:`swarm_fg.graph.detection_forms`)."""

    timing: Timing = "per_detection"
    """"per_detection": each detection at its own sample time; "snap": at the scan's arrival time."""
    detection_factor: DetectionForm = "keyframe"
    """How a detection's own time is honoured: "keyframe" (the observer's odometry offset from
    its keyframe folded into the measurement; a target pose at the detection time, or on
    ``target_pose_grid_s``; built-in gtsam factors), "auxiliary" (a pose variable per robot and
    detection time, tied to its keyframe by odometry), "custom" (one gtsam.CustomFactor with both
    offsets folded in; exact, slow) or "compact" (also the target's motion since its keyframe
    folded in, rotated by the estimated relative heading: no variable per detection; used for a
    pair only ``compact_settle_s`` after both robots joined). Range self-calibration uses
    auxiliary poses whatever this says (except "custom")."""
    target_pose_grid_s: float | None = None
    """With "keyframe": the target's pose variables on a grid of this spacing after its keyframe,
    s, shared by the detections up to the next grid time; the rest of the target's motion is
    folded in as in the compact form (``compact_heading_sigma_rad``). A grid coarser than
    ``JOINING_TARGET_GRID_S`` is used only ``compact_settle_s`` after both robots joined. None:
    the keyframe interval in the live tracker (and batch started from it), 0 in a batch graph
    from dead reckoning (whose headings would rotate the shift wrongly); 0 = a pose at each
    detection's own time (exact)."""
    compact_settle_s: float = 3.0
    """A pair's detections take the compact form (or a grid coarser than 0.5 s) only this long
    after both robots joined the graph, s: around a join, a moving target's path may be all that
    determines its heading."""
    compact_heading_sigma_rad: float = 0.05
    """1-sigma of the relative heading that rotates the target's folded-in motion, rad."""
    landmark_model: LandmarkModel = "variable"
    """Anchors as "variable" (Point2 with a prior: fast in batch LM), "constant" (a unary factor
    per detection on the observer: iSAM2 updates stay local) or "auto" (constant in the live
    tracker, variable in batch)."""
    landmark_sigma_floor_m: float = 1e-3
    """Floor on a landmark's prior sigma, m (very tight priors make iSAM2 ill-conditioned)."""

    def __post_init__(self) -> None:
        check_numeric_fields(self, error=ConfigError)
        _sigmas(self, "landmark_sigma_floor_m")
        _non_negative(self, "compact_heading_sigma_rad", "target_pose_grid_s", "compact_settle_s")
        _choice(self, "timing", TIMING_MODES)
        _choice(self, "detection_factor", DETECTION_FACTORS)
        _choice(self, "landmark_model", LANDMARK_MODELS)
        _positive(self, "landmark_sigma_floor_m")


@dataclass(frozen=True)
class PlacementSettings:
    """The gauge and the placement of robots entering the graph (:mod:`swarm_fg.graph.joining`)."""

    use_landmarks: bool = True
    """Use RunConfig.landmarks as anchors (gauge from them); False = relative mode."""
    initializer: Initializer = "placement"
    """How the first robots of a relative-mode run are placed: "placement" (a reference robot at
    the origin, the others joined one by one from detections) or "direct" (the paper's direct
    estimation on the first scans, all at once; robots it leaves undetermined join later)."""
    gauge_sigma_m: float = 1e-3
    """Prior sigma on the reference robot's first pose (relative-mode gauge), m: tight, so that the
    marginal covariances are those relative to that pose (the gauge-frame NEES)."""
    gauge_sigma_rad: float = 1e-3
    """Prior sigma on the reference robot's first heading, rad."""
    placement_window_s: float = 10.0
    """Detections of the last this many seconds are used to place a robot that joins, s."""
    placement_max_sigma_m: float = 0.3
    """A joining robot is placed only when its position sigma from those detections is below this, m."""
    placement_max_sigma_rad: float = 0.3
    """... and its heading sigma is below this, rad."""
    placement_min_detections: int = 3
    """... and at least this many detections involve it (one is never enough for 3 DOF)."""

    def __post_init__(self) -> None:
        check_numeric_fields(self, error=ConfigError)
        _sigmas(self, "gauge_sigma_m", "gauge_sigma_rad")
        _count(self, "placement_min_detections")
        _non_negative(self, "placement_window_s", "placement_max_sigma_m", "placement_max_sigma_rad")
        _choice(self, "initializer", INITIALIZERS)
        _positive(self, "gauge_sigma_m", "gauge_sigma_rad")


@dataclass(frozen=True)
class ISAM2Settings:
    """The live smoother (:mod:`swarm_fg.solvers.live`)."""

    fixed_lag_s: float | None = None
    """None = full smoother (iSAM2 keeps everything); a number = fixed-lag smoother (solvers.lag_smoother) lag,
    s (at least two keyframe intervals). A detection whose observer or target keyframe is older
    than the lag at the tick that would add it is left out (``counts["dropped_outside_lag"]``)."""
    relinearize_threshold: float = 0.01
    """iSAM2 relinearization threshold (tangent-space units: m and rad of a pose's delta); scale
    it with the sensing range (a heading delta moves a target by range x delta)."""
    relinearize_skip: int = 1
    """iSAM2 relinearizes every this many updates."""
    build_on_arrival: bool = True
    """Build a scan's factors when it arrives, wherever the next tick cannot change them, and each
    robot's next keyframe at its last odometry sample before the tick (the same factors; the work
    moves out of the tick's latency). False: everything at the tick."""
    live_covariance: bool = True
    """Compute marginal covariances of the live poses at every update (costs time with many robots)."""
    live_covariance_interval_s: float = 0.0
    """With live_covariance: recompute a robot's marginal covariance at most every this many
    seconds, s (0 = at every update, exact); in between, its last one rotated to the current heading."""
    marginalize_between_updates: bool = True
    """Fixed lag: marginalise what left the window as a step of its own once an update's estimate
    is out (:class:`~swarm_fg.solvers.lag_smoother.SplitLagSmoother`: ~0.6x the update latency,
    ~1.1x a run's CPU); False: inside every update (gtsam's IncrementalFixedLagSmoother)."""
    live_covariance_between_updates: bool = False
    """With live_covariance: take each update's marginals after its estimate is out (before the
    next event is fed), outside the update's latency; an update then carries the previous
    update's marginals rotated to its heading (one update interval old; a robot's first keyframe
    gets its own)."""
    learn_sigmas_every_s: float = 30.0
    """Fit the range/bearing sigmas to the residuals of the settled detections at the live
    estimate as soon as there are 150, then re-fit them every this many seconds of run time
    (:class:`~swarm_fg.solvers.sigma_learning.OnlineSigmas`; no ground truth), for the detections
    built from then on, s; 0 = the noise settings' sigmas throughout (what a run source with
    calibrated sigmas, MRCLAM, sets)."""

    def __post_init__(self) -> None:
        check_numeric_fields(self, error=ConfigError)
        _count(self, "relinearize_skip")
        _non_negative(self, "relinearize_threshold", "live_covariance_interval_s", "learn_sigmas_every_s")


@dataclass(frozen=True)
class BatchSettings:
    """Batch Levenberg-Marquardt (:mod:`swarm_fg.solvers.batch`)."""

    batch_init: BatchInit = "dead_reckoning"
    """Initial values: "dead_reckoning" (the builder's odometry-composed guesses) or "live" (the
    causal iSAM2 result; avoids wrong minima on long real runs)."""
    batch_init_lag_s: float | None = None
    """With ``batch_init="live"``: run that causal smoother with this fixed lag, s (None: the full
    iSAM2 smoother, whose update cost grows with the run)."""
    batch_init_update_interval_s: float = 3.0
    """With ``batch_init="live"``: that smoother updates once per this many seconds, s (0 = every
    tick; at most half of ``batch_init_lag_s``). A fixed-lag update re-eliminates its whole window,
    so fewer updates cost less."""
    batch_max_iterations: int = 100
    """Levenberg-Marquardt iteration limit."""
    batch_relative_tolerance: float = 1e-5
    """Levenberg-Marquardt stops when an iteration lowers the total error by less than this fraction."""
    batch_covariance: bool = True
    """Compute marginal covariances of the batch keyframes."""
    learn_sigmas: bool = True
    """Re-solve with the range/bearing sigmas fitted to the solution's own detection residuals
    (:mod:`swarm_fg.solvers.sigma_learning`; no ground truth): the noise settings' sigmas are
    the first pass's only. On by default because those are the paper's guesses; a run source
    whose sigmas were calibrated (MRCLAM's window) turns it off in its own defaults."""
    learn_sigmas_passes: int = 1
    """With ``learn_sigmas``: how many times the sigmas are re-fitted and the run re-solved."""

    def __post_init__(self) -> None:
        check_numeric_fields(self, error=ConfigError)
        _count(self, "batch_max_iterations", "learn_sigmas_passes")
        _choice(self, "batch_init", BATCH_INITS)
        if not 0 < self.batch_relative_tolerance < 1:
            raise ConfigError(f"batch_relative_tolerance must be in (0, 1), got {self.batch_relative_tolerance!r}")
        _non_negative(self, "batch_init_update_interval_s")


@dataclass(frozen=True)
class SelfCalSettings:
    """Range and odometry scale self-calibration (:mod:`swarm_fg.graph.selfcal`, :mod:`swarm_fg.solvers.odomcal`)."""

    self_calibrate_range: bool = False
    """Estimate a range scale per observer (measured = scale * true range) as a graph variable."""
    range_scale_prior_sigma: float = 0.1
    """1-sigma of the range-scale prior around 1 (the calibration file's value), dimensionless."""
    range_scale_model: RangeScaleModel = "receiver"
    """"receiver" (one scale per observer's receiver) or "receiver_beacon" (times a per-target
    beacon factor: LED brightness and the frequency bin's scalloping differ per transmitter)."""
    beacon_scale_prior_sigma: float = 0.05
    """1-sigma of a beacon factor's prior around 1, dimensionless."""
    range_scale_log: bool = True
    """Self-calibrating range residual in log form, log(scale * d / range), sigma
    sigma_range_m / 0.61 m (IR range noise is relative: the linear form's scale is biased by
    exp(sigma^2 / 2)). False = linear residual scale * d - range."""
    saturation_magnitude: float | None = 2.8
    """Peak strength (raw, 5-sample sum) at or above which a self-calibrating detection is
    saturated: its range is an upper bound, so it gets a bearing-only factor (reference §1.7).
    None = never; detections without a magnitude are never saturated."""
    self_calibrate_odometry: bool = False
    """Estimate per-robot forward and angular odometry scale factors as graph variables."""
    odometry_scale_prior_sigma: float = 0.1
    """1-sigma of the odometry-scale priors around 1, dimensionless."""
    odometry_scale_online: bool = False
    """Live tracker only: estimate each robot's (forward, angular) odometry scale from the
    smoother's recent trajectory and scale the odometry fed to the graph from then on (an outer
    loop, :mod:`swarm_fg.solvers.odomcal`; no graph variable). Batch LM from dead reckoning is not
    affected; batch LM started from the live result gets the scaled odometry too."""
    odometry_scale_online_gain: float = 0.1
    """Damping of that loop: the fraction (exponent) of each measured ratio applied per update, in [0, 1]."""
    odometry_scale_online_window_s: float = 120.0
    """Smoothed keyframes of the last this many seconds are compared with the odometry, s."""

    def __post_init__(self) -> None:
        check_numeric_fields(self, error=ConfigError)
        _non_negative(self, "range_scale_prior_sigma", "odometry_scale_prior_sigma")
        _choice(self, "range_scale_model", RANGE_SCALE_MODELS)
        _positive(self, "beacon_scale_prior_sigma")
        if not 0.0 <= self.odometry_scale_online_gain <= 1.0:
            raise ConfigError(f"odometry_scale_online_gain must be in [0, 1], got {self.odometry_scale_online_gain!r}")
        _positive(self, "odometry_scale_online_window_s")


@dataclass(frozen=True)
class AssociationSettings:
    """Identity of detections whose beacon bin is shared (:mod:`swarm_fg.graph.association`)."""

    mode: AssociationMode = "given"
    """(flat name ``association``) "given" (drop detections with ``target`` None), "gated" (gate
    candidates on the predicted relative position, keep confident unique matches) or
    "max_mixture" (also keep gated-ambiguous ones as a max-mixture factor)."""
    association_gate_chi2: float = 13.8
    """Mahalanobis gate on (range, bearing) of a candidate (2-dof chi-square, 99.9 %)."""
    association_min_confidence: float = 0.95
    """A detection is assigned when its best candidate's posterior probability reaches this."""

    def __post_init__(self) -> None:
        check_numeric_fields(self, error=ConfigError)
        _choice(self, "mode", ASSOCIATION_MODES, "association")
        _non_negative(self, "association_gate_chi2")


#: group attribute of EstimatorSettings -> its class
GROUPS: dict[str, type] = {
    "noise": NoiseSettings,
    "odometry": OdometrySettings,
    "detections": DetectionSettings,
    "placement": PlacementSettings,
    "isam2": ISAM2Settings,
    "batch": BatchSettings,
    "selfcal": SelfCalSettings,
    "association": AssociationSettings,
}
#: a group field whose flat name differs: (group, field) -> flat name
_RENAMED = {("association", "mode"): "association"}
#: flat name -> (group, field)
_FLAT: dict[str, tuple[str, str]] = {
    _RENAMED.get((g, f.name), f.name): (g, f.name) for g, cls in GROUPS.items() for f in fields(cls)
}


def flatten_groups(table: dict[str, Any], where: str = "") -> dict[str, Any]:
    """Flat settings names from a mapping that may hold group tables too
    (``{"noise": {"huber_k": 2}, "fixed_lag_s": 3}`` -> ``{"huber_k": 2, "fixed_lag_s": 3}``);
    ConfigError on an unknown field of a group table."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key in GROUPS and isinstance(value, dict):
            known = {f.name for f in fields(GROUPS[key])}
            for name, v in value.items():
                if name not in known:
                    raise ConfigError(f"unknown estimator setting {key}.{name} ({where or 'settings'})")
                out[_RENAMED.get((key, name), name)] = v
        else:
            out[key] = value
    return out


@dataclass(frozen=True, init=False)
class EstimatorSettings:
    """How the factor graph is built and solved: one frozen group per job (see the module doc).

    ``EstimatorSettings(noise=NoiseSettings(...), ...)`` takes groups; flat keywords (the names of
    TOML files and run configs, e.g. ``fixed_lag_s=3.0``) are accepted too and replace fields of
    the given (or default) groups. ConfigError on an unknown name or a bad value."""

    noise: NoiseSettings = field(default_factory=NoiseSettings)
    odometry: OdometrySettings = field(default_factory=OdometrySettings)
    detections: DetectionSettings = field(default_factory=DetectionSettings)
    placement: PlacementSettings = field(default_factory=PlacementSettings)
    isam2: ISAM2Settings = field(default_factory=ISAM2Settings)
    batch: BatchSettings = field(default_factory=BatchSettings)
    selfcal: SelfCalSettings = field(default_factory=SelfCalSettings)
    association: AssociationSettings = field(default_factory=AssociationSettings)

    def __init__(
        self,
        noise: NoiseSettings | None = None,
        odometry: OdometrySettings | None = None,
        detections: DetectionSettings | None = None,
        placement: PlacementSettings | None = None,
        isam2: ISAM2Settings | None = None,
        batch: BatchSettings | None = None,
        selfcal: SelfCalSettings | None = None,
        association: AssociationSettings | str | None = None,
        **flat: Any,
    ) -> None:
        groups = dict(
            noise=noise,
            odometry=odometry,
            detections=detections,
            placement=placement,
            isam2=isam2,
            batch=batch,
            selfcal=selfcal,
            association=association,
        )
        if isinstance(association, str):  # the flat name of the association mode
            flat["association"], groups["association"] = association, None
        unknown = set(flat) - set(_FLAT)
        if unknown:
            raise ConfigError(f"unknown estimator settings: {sorted(unknown)}")
        per_group: dict[str, dict[str, Any]] = {}
        for name, value in flat.items():
            g, f = _FLAT[name]
            per_group.setdefault(g, {})[f] = value
        for g, cls in GROUPS.items():
            obj = groups[g]
            if obj is None:
                obj = cls(**per_group.get(g, {}))
            elif not isinstance(obj, cls):
                raise ConfigError(f"{g} must be a {cls.__name__}, got {type(obj).__name__}")
            elif g in per_group:
                obj = replace(obj, **per_group[g])
            object.__setattr__(self, g, obj)
        self.__post_init__()

    def __post_init__(self) -> None:
        """Checks across groups: the lags hold at least two keyframe intervals."""
        kf = self.odometry.keyframe_interval_s
        if self.batch.batch_init_lag_s is not None and self.batch.batch_init_lag_s < 2.0 * kf:
            raise ConfigError(
                f"batch_init_lag_s must be at least two keyframe intervals "
                f"({2 * kf} s), got {self.batch.batch_init_lag_s}"
            )
        if self.isam2.fixed_lag_s is not None and self.isam2.fixed_lag_s < 2.0 * kf:
            raise ConfigError(
                f"fixed_lag_s must be at least two keyframe intervals ({2 * kf} s), got {self.isam2.fixed_lag_s}"
            )

    @staticmethod
    def flat_names() -> tuple[str, ...]:
        """Every flat setting name (TOML keys, ``with_overrides`` keywords)."""
        return tuple(_FLAT)

    def to_flat(self) -> dict[str, Any]:
        """Every setting by its flat name."""
        return {name: getattr(getattr(self, g), f) for name, (g, f) in _FLAT.items()}

    def with_overrides(self, **overrides: Any) -> EstimatorSettings:
        """A copy with some settings replaced by flat name (``None`` values are ignored; group
        tables such as ``noise={"huber_k": 2.0}`` are accepted); ConfigError on unknown names."""
        overrides = {k: v for k, v in flatten_groups(overrides).items() if v is not None}
        unknown = set(overrides) - set(_FLAT)
        if unknown:
            raise ConfigError(f"unknown estimator settings: {sorted(unknown)}")
        groups = {g: getattr(self, g) for g in GROUPS}
        if "association" in overrides:  # the association mode's flat name is also its group's name
            g, f = _FLAT["association"]
            groups[g] = replace(groups[g], **{f: overrides.pop("association")})
        return EstimatorSettings(**groups, **overrides)
