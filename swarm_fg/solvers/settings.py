"""Settings of the factor-graph estimators (batch LM and live iSAM2), one frozen dataclass.

Every default traces to the paper (Miller & Wallace: sigma_dist = 15 cm, sigma_angle = 0.15 rad,
~1 Hz scans), the hardware notes (stepper odometry: exact except for ~1 s slip
episodes) or a measurement on separate simulated calibration runs (the noise characterisation
of the noise_test scenario, seed 101; the odometry fit on a flock run, seed 101): see
``benchmarks/bench_accuracy.py``, which re-measures them beside the scored figures.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from ..core.errors import ConfigError

__all__ = ["EstimatorSettings", "ROBUST_KERNELS", "TIMING_MODES", "BATCH_INITS", "DETECTION_FACTORS", "INITIALIZERS", "LANDMARK_MODELS", "RANGE_SCALE_MODELS"]

ROBUST_KERNELS = ("huber", "cauchy", "none")
TIMING_MODES = ("per_detection", "snap")
BATCH_INITS = ("dead_reckoning", "live")
DETECTION_FACTORS = ("keyframe", "compact", "auxiliary", "custom")
INITIALIZERS = ("placement", "direct")
LANDMARK_MODELS = ("auto", "variable", "constant")
RANGE_SCALE_MODELS = ("receiver", "receiver_beacon")


@dataclass(frozen=True)
class EstimatorSettings:
    """How the factor graph is built and solved. SI units throughout."""

    sigma_range_m: float = 0.15
    """1-sigma of a range measurement, m (paper: sigma_dist = 15 cm, outliers included). The
    noise characterisation (noise_test) measures a 7.5 cm core of good readings, the right sigma
    beside the robust kernel: 0.075 with ``huber_k`` 1.31 halves the batch error in simulation
    (``benchmarks/bench_accuracy.py``); not the default yet because the joining robots'
    placement (graph/placement.py) then reports false ambiguities (see its Gauss-Newton)."""
    sigma_bearing_rad: float = 0.15
    """1-sigma of a bearing measurement, rad (paper: sigma_angle = 0.15 rad ~ 8 deg, which also
    covers the ~0.5 s sweep delay that ``timing="per_detection"`` models; the noise
    characterisation measures 0.018-0.020 rad against ground truth)."""
    sigma_range_per_m: float = 0.0
    """Extra range sigma per metre of range (m/m); 0 for the swarm's IR sensor, >0 for cameras."""
    robust: str = "huber"
    """Robust kernel on range/bearing factors: "huber", "cauchy" or "none"."""
    huber_k: float = 1.345
    """Threshold of the robust kernel in whitened units (sigmas); also the Cauchy scale (1.345:
    95 % efficiency under Gaussian noise; the noise characterisation's minimax k for the natural
    ~6 % outlier share is 1.31)."""
    keyframe_interval_s: float = 1.0
    """Time between keyframes of a robot (one iSAM2 update per keyframe tick), s."""
    timing: str = "per_detection"
    """"per_detection": each detection at its own sample time; "snap": at the scan's arrival time."""
    detection_factor: str = "keyframe"
    """How a detection's own time is honoured: "keyframe" (the observer's odometry offset from its
    keyframe folded into the measurement, exact in the mean, first-order in the noise; a pose
    variable only for the target at the detection time; built-in gtsam factors, fastest exact
    form), "auxiliary" (a pose variable per robot and detection time, tied to its keyframe by the
    odometry offset with its covariance) or "custom" (one gtsam.CustomFactor with both offsets
    folded in; exact, ~40x slower). "compact" (live tracker, large swarms) also folds in the
    target's motion since its keyframe, rotated by the relative heading estimated when the
    detection is added (error ~ offset x heading error, covered by ``compact_heading_sigma_rad``):
    no variable at all per detection, ~2x less live CPU at 20-200 robots. It drops what a moving
    target's path says about that target's heading, which may be all that determines a robot
    joining on detections of one robot alone (MRCLAM dataset 6, t = 15 s: iSAM2 failed), so a
    pair's detections use it only ``compact_settle_s`` after both robots joined (the exact
    keyframe form before); exact when the estimate is (noise-free runs). Range self-calibration
    always uses "auxiliary"."""
    target_pose_grid_s: float | None = None
    """With ``detection_factor="keyframe"``: the target's pose variables sit on a grid of this
    spacing after its keyframe, s, one per robot and grid time, shared by the detections up to
    the next grid time; the target's motion from the grid time to the detection time is folded
    into the measurement as in the compact form (rotated by the estimated relative heading, with
    ``compact_heading_sigma_rad``), over at most this long. A grid finer than the keyframes
    keeps some of the heading coupling the compact form drops (a grid pose is tied to its
    keyframe by the odometry); a grid of the keyframe interval puts every target pose on the
    target's keyframe (no variable per detection, like the compact form). Like the compact
    form, a grid coarser than 0.5 s is used only ``compact_settle_s`` after both robots joined
    (a 0.5 s grid before: ``graph.builder.JOINING_TARGET_GRID_S``), and the shift uses the
    heading estimated when the detection is added: exact when that estimate is (noise-free
    runs), but batch LM from dead reckoning would rotate it by a dead-reckoned heading. So the
    default (None) is the keyframe interval in the live tracker (and batch started from it) and
    0 in a batch graph built from dead reckoning; 0 = a pose at each detection's own time
    (exact). Measured (benchmarks/results/live_grid.md, 2026-12-15; docs/mrclam.md): live
    tracking of 100 robots with a 3 s lag ran at 6.6x real time (CPU) exact, 9.4x at 0.5 s (1.4x)
    and 10.4x at the keyframe interval (1.6x; the default since 2026-12-14 22:00 UTC), with the
    live error the same to 0.1 mm (0.0547-0.0548 m); dataset 6's within 0.5 mm."""
    compact_settle_s: float = 3.0
    """With ``detection_factor="compact"`` (or a target-pose grid coarser than 0.5 s): a pair's
    detections take that form only this long after both robots joined the graph (before, the
    exact keyframe form; for the grid, a 0.5 s grid), s."""
    compact_heading_sigma_rad: float = 0.05
    """With ``detection_factor="compact"``: 1-sigma of the relative heading used to rotate the
    target's motion, rad."""
    odom_sigma_per_sqrt_m: float = 0.0082
    """Translational odometry noise growth: sigma (m) after 1 m of travel (random walk), m/sqrt(m).
    The odometry defaults are the Gaussian equivalent of the stepper robots' wheel slip (exact
    otherwise), fitted on a separate simulated calibration run (flock, 5 robots, 300 s, seed
    101; ``benchmarks/bench_accuracy.py``)."""
    odom_sigma_rad_per_sqrt_rad: float = 0.038
    """Heading noise growth with the angle turned: sigma (rad) after 1 rad of turning (same fit)."""
    odom_sigma_rad_per_sqrt_m: float = 0.073
    """Heading noise growth with the distance travelled: sigma (rad) after 1 m (same fit)."""
    odom_sigma_floor_m: float = 1e-3
    """Translational sigma floor of one keyframe-to-keyframe odometry factor, m (never singular;
    numerical only: stepper odometry without slip is exact)."""
    odom_sigma_floor_rad: float = 1e-3
    """Heading sigma floor of one keyframe-to-keyframe odometry factor, rad."""
    odom_sigma_per_sqrt_s_m: float = 0.0
    """Translational noise that grows with time alone (slip while standing), m/sqrt(s)."""
    odom_robust: str = "huber"
    """Robust kernel on odometry factors against wheel slip: "huber", "cauchy" or "none"."""
    odom_huber_k: float = 3.0
    """Threshold of the odometry robust kernel, whitened units."""
    max_extrapolation_s: float = 1.5
    """How long a robot's last twist is held after its last odometry message before its pose is
    unknown (detections later than that are dropped and counted), s."""
    gap_sigma_m_per_s: float = 0.05
    """Extra translational sigma per second of an odometry gap longer than max_extrapolation_s."""
    gap_sigma_rad_per_s: float = 0.1
    """Extra heading sigma per second of an odometry gap."""
    gauge_sigma_m: float = 1e-3
    """Prior sigma on the reference robot's first pose (relative mode gauge), m. The gauge is
    arbitrary; tight, so that the marginal covariances are those of the poses relative to that
    first pose (what the gauge-frame NEES of ``swarm_fg.metrics.scoring`` checks)."""
    gauge_sigma_rad: float = 1e-3
    """Prior sigma on the reference robot's first heading, rad."""
    landmark_model: str = "variable"
    """Anchors as "variable" (Point2 with a prior: fast in batch LM), "constant" (a unary factor
    per detection on the observer: no coupling through the anchor, so iSAM2 updates stay local)
    or "auto" (constant in the live tracker, variable in batch)."""
    landmark_sigma_floor_m: float = 1e-3
    """Floor on a landmark's prior sigma, m (very tight priors make iSAM2 ill-conditioned)."""
    use_landmarks: bool = True
    """Use RunConfig.landmarks as anchors (gauge from them); False = relative mode."""
    initializer: str = "placement"
    """How the first robots of a relative-mode run are placed: "placement" (a reference robot at
    the origin, the others joined one by one from detections, exact with moving robots) or
    "direct" (swarm_fg.init.initialize_from_scans on the first scans: the paper's direct
    estimation, all at once; robots it leaves undetermined join later by placement)."""
    placement_window_s: float = 10.0
    """Detections of the last this many seconds are used to place a robot that joins, s."""
    placement_max_sigma_m: float = 0.3
    """A joining robot is placed only when its position sigma from those detections is below this, m."""
    placement_max_sigma_rad: float = 0.3
    """... and its heading sigma is below this, rad."""
    placement_min_detections: int = 3
    """... and at least this many detections involve it (one is never enough for 3 DOF)."""
    fixed_lag_s: float | None = None
    """None = full smoother (iSAM2 keeps all); a number = IncrementalFixedLagSmoother lag, s. A
    detection whose observer or target keyframe is older than the lag at the tick that would add
    it is left out (``counts["dropped_outside_lag"]``): the simulated swarm's scans arrive up to
    ~2 s after their first detection, so 3 s keeps them all and 2 s (the shortest allowed) nearly all."""
    relinearize_threshold: float = 0.01
    """iSAM2 relinearization threshold (tangent-space units: m and rad of a pose's delta). Chosen
    from measurements (2026-12-15; 0.003 before): with the full smoother, 20 robots x 60 s, the
    update median/p95 19.3/34.0 ms vs 27.6/49.8 ms, live error 0.0244 m both; issue 4's seeds
    1-5 the same errors (mean 0.0130 m) and NEES (1.90) at 28 % less CPU; MRCLAM dataset 6 live
    relative 0.1057 vs 0.1056 m, landmark 0.0937 both, 17 % less CPU. 0.03 and 0.1 are faster
    still but cost MRCLAM 1 % and 3 %. A fixed-lag window relinearizes nearly all of itself
    every update whatever the threshold (its variables share factors): no change there. Scale
    it with the sensing range (a heading delta moves a target by range x delta): the MRCLAM
    defaults, for a camera that sees to 8.6 m, keep 0.003."""
    relinearize_skip: int = 1
    """iSAM2 relinearizes every this many updates."""
    build_on_arrival: bool = True
    """Live tracker: turn a scan's detections into factors when the scan arrives, wherever the
    next tick cannot change them (both robots in the graph, odometry covering the detection;
    :meth:`swarm_fg.graph.builder.GraphBuilder.build_arrived`), and each robot's keyframe of the
    next tick at its last odometry sample before it (``GraphBuilder.prepare_ahead``), instead of
    at the tick. The same factors reach the smoother; the work moves out of the tick's latency
    (CPU in the estimate's ``info["arrival_build_cpu_s"]``). False: everything at the tick."""
    live_covariance: bool = True
    """Compute marginal covariances of the live poses at every update (costs time with many robots)."""
    live_covariance_interval_s: float = 0.0
    """With live_covariance: recompute a robot's marginal covariance at most every this many
    seconds (0 = at every update, exact). Between recomputations a live pose carries its last
    computed tangent-frame covariance rotated to its current heading (at most this old; the age
    is in each update's status and the estimate's info)."""
    batch_init: str = "dead_reckoning"
    """Initial values of batch LM: "dead_reckoning" (the builder's odometry-composed guesses) or
    "live" (the causal iSAM2 result; avoids wrong minima on long real runs)."""
    batch_init_lag_s: float | None = None
    """With ``batch_init="live"``: run that causal smoother with this fixed lag (s), each
    variable starting LM where it left the window, instead of the full iSAM2 smoother (None),
    whose update cost grows with the run."""
    batch_init_update_interval_s: float = 3.0
    """With ``batch_init="live"``: that causal smoother runs one update per this many seconds,
    each with the factors of the keyframe ticks since (0 = one update per tick; at most half
    of ``batch_init_lag_s``, so variables reach the window well before they leave). A fixed-lag
    update re-eliminates its whole window, so its cost is per update: on MRCLAM dataset 6 the
    updates' CPU fell 2.7x at 3 s with the batch result unchanged to 0.3 mm (docs/mrclam.md)."""
    batch_max_iterations: int = 100
    """Levenberg-Marquardt iteration limit."""
    batch_relative_tolerance: float = 1e-5
    """Levenberg-Marquardt stops when an iteration lowers the total error by less than this
    fraction (1e-5: on MRCLAM dataset 6 the positions agree with 1e-7's to 0.1 mm, in about half
    the iterations; ``benchmarks/bench_mrclam.py``)."""
    batch_covariance: bool = True
    """Compute marginal covariances of the batch keyframes."""
    self_calibrate_range: bool = False
    """Estimate a range scale per observer (measured = scale * true range) as a graph variable
    (swarm_fg.graph.selfcal); needs detection_factor="auxiliary"."""
    range_scale_prior_sigma: float = 0.1
    """1-sigma of the range-scale prior around 1 (the calibration file's value), dimensionless."""
    range_scale_model: str = "receiver"
    """Range self-calibration model: "receiver" (one scale per observer's receiver) or
    "receiver_beacon" (receiver scale times a per-target beacon factor: the hardware has no
    per-transmitter term although LED brightness and the frequency bin's scalloping differ,
    reference §7; the simulator's beacon brightness spread gives +-2.6 % per target)."""
    beacon_scale_prior_sigma: float = 0.05
    """1-sigma of a beacon factor's prior around 1, dimensionless (the simulator's 5 % log
    brightness spread is 2.6 % of range; the 1.45 dB scalloping loss of one bin would be ~9 %)."""
    range_scale_log: bool = True
    """Self-calibrating range residual in log form, log(scale * d / range), sigma
    sigma_range_m / 0.61 m (the paper's 15 cm at 61 cm): the IR range noise is relative
    (log-normal), so the linear residual's scale estimate is biased by exp(sigma^2 / 2)
    (+0.64 % at the simulator's 11.3 %). False = linear residual scale * d - range."""
    saturation_magnitude: float | None = 2.8
    """Peak strength (raw, 5-sample sum) at or above which a self-calibrating detection is
    saturated: its range is an upper bound, so it gets a bearing-only factor (reference §1.7:
    saturation at 2.85-2.92; 2.8 catches the plateau). None = never. Detections without a
    magnitude (MRCLAM, legacy frames that carry centimetres) are never treated as saturated."""
    self_calibrate_odometry: bool = False
    """Estimate per-robot forward and angular odometry scale factors as graph variables."""
    odometry_scale_prior_sigma: float = 0.1
    """1-sigma of the odometry-scale priors around 1, dimensionless."""
    odometry_scale_online: bool = False
    """Live tracker only: estimate each robot's (forward, angular) odometry scale from the
    smoother's own recent trajectory and scale the odometry fed to the graph from then on (an
    outer loop, :mod:`swarm_fg.solvers.odomcal`; no graph variable, so iSAM2's cost is unchanged).
    Batch LM from dead reckoning is not affected; batch LM started from the live result
    (``batch_init="live"``) optimises the live graph, so it gets the scaled odometry too."""
    odometry_scale_online_gain: float = 0.1
    """Damping of that loop: the fraction (exponent) of each measured ratio applied per update
    (0.1 at one update per 10 s: a ~100 s time constant, several windows averaged)."""
    odometry_scale_online_window_s: float = 120.0
    """Smoothed keyframes of the last this many seconds are compared with the odometry, s."""
    association: str = "given"
    """Identity of detections whose beacon bin is shared (Detection.target None): "given" (drop
    them), "gated" (gate candidates on the predicted relative position, keep confident unique
    matches) or "max_mixture" (also keep gated-ambiguous ones as a max-mixture factor)."""
    association_gate_chi2: float = 13.8
    """Mahalanobis gate (2 dof chi-square, 99.9 %) on (range, bearing) of a candidate."""
    association_min_confidence: float = 0.95
    """A detection is assigned when its best candidate's posterior probability reaches this."""

    def __post_init__(self) -> None:
        from ..core.validate import check_numeric_fields

        check_numeric_fields(self, error=ConfigError)
        from ..core.validate import MIN_SIGMA

        for name in ("sigma_range_m", "sigma_bearing_rad", "odom_sigma_floor_m", "odom_sigma_floor_rad",
                     "gauge_sigma_m", "gauge_sigma_rad", "landmark_sigma_floor_m"):
            if not getattr(self, name) >= MIN_SIGMA:
                raise ConfigError(f"{name} must be >= {MIN_SIGMA:g}, got {getattr(self, name)!r}")
        for name in ("relinearize_skip", "batch_max_iterations", "placement_min_detections"):
            if not 1 <= getattr(self, name) <= 1_000_000:
                raise ConfigError(f"{name} must be 1..1000000, got {getattr(self, name)!r}")
        for name in ("sigma_range_per_m", "odom_sigma_per_sqrt_m", "odom_sigma_rad_per_sqrt_rad",
                     "odom_sigma_rad_per_sqrt_m", "odom_sigma_per_sqrt_s_m", "gap_sigma_m_per_s", "gap_sigma_rad_per_s",
                     "range_scale_prior_sigma", "odometry_scale_prior_sigma", "placement_window_s",
                     "placement_max_sigma_m", "placement_max_sigma_rad", "relinearize_threshold",
                     "compact_heading_sigma_rad", "association_gate_chi2"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.robust not in ROBUST_KERNELS:
            raise ConfigError(f"robust must be one of {ROBUST_KERNELS}, got {self.robust!r}")
        if self.odom_robust not in ROBUST_KERNELS:
            raise ConfigError(f"odom_robust must be one of {ROBUST_KERNELS}, got {self.odom_robust!r}")
        if self.timing not in TIMING_MODES:
            raise ConfigError(f"timing must be one of {TIMING_MODES}, got {self.timing!r}")
        if self.detection_factor not in DETECTION_FACTORS:
            raise ConfigError(f"detection_factor must be one of {DETECTION_FACTORS}, got {self.detection_factor!r}")
        if self.initializer not in INITIALIZERS:
            raise ConfigError(f"initializer must be one of {INITIALIZERS}, got {self.initializer!r}")
        if self.landmark_model not in LANDMARK_MODELS:
            raise ConfigError(f"landmark_model must be one of {LANDMARK_MODELS}, got {self.landmark_model!r}")
        if self.range_scale_model not in RANGE_SCALE_MODELS:
            raise ConfigError(f"range_scale_model must be one of {RANGE_SCALE_MODELS}, got {self.range_scale_model!r}")
        if not self.beacon_scale_prior_sigma > 0:
            raise ConfigError(f"beacon_scale_prior_sigma must be > 0, got {self.beacon_scale_prior_sigma!r}")
        if self.association not in ("given", "gated", "max_mixture"):
            raise ConfigError(f"association must be one of ('given', 'gated', 'max_mixture'), got {self.association!r}")
        if self.batch_init not in BATCH_INITS:
            raise ConfigError(f"batch_init must be one of {BATCH_INITS}, got {self.batch_init!r}")
        for name in ("sigma_range_m", "sigma_bearing_rad", "keyframe_interval_s", "huber_k", "odom_huber_k",
                     "odom_sigma_floor_m", "odom_sigma_floor_rad", "gauge_sigma_m", "gauge_sigma_rad",
                     "landmark_sigma_floor_m", "max_extrapolation_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.target_pose_grid_s is not None and not self.target_pose_grid_s >= 0:
            raise ConfigError(f"target_pose_grid_s must be >= 0, got {self.target_pose_grid_s!r}")
        if not self.compact_settle_s >= 0:
            raise ConfigError(f"compact_settle_s must be >= 0, got {self.compact_settle_s!r}")
        if not 0 < self.batch_relative_tolerance < 1:
            raise ConfigError(f"batch_relative_tolerance must be in (0, 1), got {self.batch_relative_tolerance!r}")
        if not 0.0 <= self.odometry_scale_online_gain <= 1.0:
            raise ConfigError(f"odometry_scale_online_gain must be in [0, 1], got {self.odometry_scale_online_gain!r}")
        if not self.odometry_scale_online_window_s > 0:
            raise ConfigError(f"odometry_scale_online_window_s must be > 0, got {self.odometry_scale_online_window_s!r}")
        if not self.live_covariance_interval_s >= 0:
            raise ConfigError(f"live_covariance_interval_s must be >= 0, got {self.live_covariance_interval_s!r}")
        if self.batch_init_lag_s is not None and self.batch_init_lag_s < 2.0 * self.keyframe_interval_s:
            raise ConfigError(f"batch_init_lag_s must be at least two keyframe intervals "
                              f"({2 * self.keyframe_interval_s} s), got {self.batch_init_lag_s}")
        if not self.batch_init_update_interval_s >= 0:
            raise ConfigError(f"batch_init_update_interval_s must be >= 0, got {self.batch_init_update_interval_s!r}")
        if self.fixed_lag_s is not None and self.fixed_lag_s < 2.0 * self.keyframe_interval_s:
            raise ConfigError(f"fixed_lag_s must be at least two keyframe intervals "
                              f"({2 * self.keyframe_interval_s} s), got {self.fixed_lag_s}")

    def with_overrides(self, **overrides: Any) -> "EstimatorSettings":
        """A copy with some fields replaced (``None`` values are ignored); ConfigError on unknown names."""
        known = {f.name for f in fields(self)}
        unknown = set(overrides) - known
        if unknown:
            raise ConfigError(f"unknown estimator settings: {sorted(unknown)}")
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})
