"""Import a run of the UTIAS MRCLAM dataset (Leung et al., IJRR 2011) as swarm_fg events.

(Over 500 lines for a reason: one job, the import; about 120 of them are this description of the
format and the commented evidence of each sensor default, which belong next to the code using them.)

A run folder holds ``Barcodes.dat``, ``Landmark_Groundtruth.dat`` and, for robots k = 1..5,
``Robotk_Odometry.dat`` (t, v [m/s], omega [rad/s]), ``Robotk_Measurement.dat`` (t, *barcode*,
range [m], bearing [rad, CCW]) and ``Robotk_Groundtruth.dat`` (Vicon t, x, y, theta). Every file
starts with ``#`` comment lines; lines end in CRLF; times are Unix seconds with ms resolution.

What :func:`import_mrclam` makes of it:

* robots 1..5 (subjects 1..5) become :class:`~swarm_fg.core.events.RobotInfo` with ids 1..5,
  ``bin=None`` (identity comes from the barcodes), wheel base 0.26 m (iRobot Create; only
  informational, the odometry is already v/omega);
* landmarks (subjects 6..20, ids = subject ids) with their Vicon positions become
  :class:`~swarm_fg.core.events.Landmark` anchors (sigma = the larger of the two listed std-devs);
* odometry rows become :class:`~swarm_fg.core.events.Odometry` (zero-order hold); rows with equal
  times keep the last one (the others would hold for zero seconds), out-of-order rows are sorted;
* measurements are mapped through the run's own ``Barcodes.dat`` (a barcode not listed there is
  a misread: dropped and counted); the measurements of one robot with the same timestamp form one
  :class:`~swarm_fg.core.events.Scan` whose detections carry that time. A measurement taken while the
  observer (or the robot it sees) has no odometry -- before its first or after its last sample --
  references a pose that does not exist: dropped and counted;
* Vicon rows become :class:`~swarm_fg.core.events.GroundTruth`. A truth stream that ends early (robot
  1 of dataset 6 stops at ~772 s) simply ends: ``config.params["truth_span_s"]`` and
  ``["truth_gaps_s"]`` tell evaluators where truth exists, so they mask rather than extrapolate;
* times are shifted so the imported window starts at 0; ``config.params["epoch_unix_s"]`` is the
  Unix time of t = 0 (``["run_epoch_unix_s"]`` that of the run's first row, ``["window_start_s"]``
  the offset of the window into the run).

Lines that cannot be parsed (wrong column count, not numbers, non-finite values) are skipped and
counted in :class:`ImportStats` with their ``file:line``; a missing file or a folder that is not an
MRCLAM run is an :class:`~swarm_fg.core.errors.InputError` naming what is missing.

Sensor model (``MRCLAM_ESTIMATOR_DEFAULTS``, also stored in ``config.params["estimator_defaults"]``):
the monocular camera sees +-0.6 rad, ranges 0.9..8.6 m, and its range error grows with range.
The defaults were fitted by :func:`swarm_fg.calibration.sensor_fit.fit_sensor_model` on a *calibration window* -- the first 120 s
of dataset 6, robot-to-landmark measurements against Vicon truth and the surveyed landmarks --
and are used unchanged for every run and every window (docs/mrclam.md has the procedure and the
numbers). Keys are :class:`swarm_fg.solvers.EstimatorSettings` field names (range sigma =
``sigma_range_m + sigma_range_per_m * range``); ``swarm-fg batch``/``track`` apply them.
They also switch on the live tracker's online odometry-scale loop (``odometry_scale_online``:
the Creates' odometry runs long; estimated from the smoother's own trajectory, no truth)
and start batch LM from the live result (``batch_init="live"``), which carries those scales.
"""

from __future__ import annotations

import logging
import math
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import InputError
from ..core.events import Detection, Event, GroundTruth, Landmark, Odometry, RobotInfo, RunConfig, Scan
from ..core.run import LazyEvents, RunLog

__all__ = [
    "import_mrclam",
    "import_mrclam_run",
    "ImportStats",
    "MRCLAM_ESTIMATOR_DEFAULTS",
    "MRCLAM_ROBOT_SUBJECTS",
    "MRCLAM_WHEEL_BASE_M",
    "MRCLAM_CALIBRATION_WINDOW_S",
    "required_files",
    "truth_files",
]

log = logging.getLogger(__name__)

#: MRCLAM subjects that are robots (ids 1..5 here too); every run of the dataset has these five.
MRCLAM_ROBOT_SUBJECTS: tuple[int, ...] = (1, 2, 3, 4, 5)
#: iRobot Create wheel base, m (informational: MRCLAM odometry is v/omega already).
MRCLAM_WHEEL_BASE_M = 0.26
#: The calibration window the sensor defaults were fitted on: dataset 6, [0, 120) s.
MRCLAM_CALIBRATION_WINDOW_S: tuple[float, float] = (0.0, 120.0)
#: A gap in Vicon truth longer than this (s) is listed in ``params["truth_gaps_s"]``.
TRUTH_GAP_S = 0.5

#: Measurement-model defaults for MRCLAM runs, keyed by ``EstimatorSettings`` field names.
#: Fitted on the calibration window only (dataset 6, 0-120 s; procedure in docs/mrclam.md, the
#: fit and the choices with their evidence in docs/design-notes.md, "MRCLAM sensor-model
#: defaults"): range sigma = sigma_range_m + sigma_range_per_m * range; bearing sigma floored at
#: 0.01 rad above the per-detection fit (detections of one landmark are correlated through the
#: camera/Vicon time alignment); the estimator's default robust kernel (Cauchy at 2.385 sigmas);
#: the landmark ranges' correlation in time (``range_correlation_time_s``, graph.correlation).
MRCLAM_ESTIMATOR_DEFAULTS: dict[str, Any] = {
    "sigma_range_m": 0.03,
    "sigma_range_per_m": 0.03,
    "sigma_bearing_rad": 0.01,
    "robust": "cauchy",
    "huber_k": 2.385,
    # the range errors of one robot's detections of one landmark are correlated over seconds
    # (autocorrelation fitted on the calibration window, benchmarks/bench_mrclam_model.py: share
    # 0.99, tau 3.24 s) while the camera sees a landmark ~4 times a second: a detection soon after
    # the pair's previous one gets a larger range sigma (swarm_fg.graph.correlation). Robot-to-robot
    # detections stay white (the model on them too costs accuracy, design notes "MRCLAM accuracy")
    "range_correlation_time_s": 3.2,
    "range_correlated_share": 1.0,
    "correlation_landmarks_only": True,
    # MRCLAM odometry is the Creates' own v/omega estimate, biased long, unlike the swarm's
    # stepper odometry (exact but for slip), which the swarm defaults are fitted to; MRCLAM uses
    # the generic random-walk odometry model with its gauge and floors (design notes, "MRCLAM
    # odometry noise")
    "odom_sigma_per_sqrt_m": 0.03,
    "odom_sigma_rad_per_sqrt_rad": 0.05,
    "odom_sigma_rad_per_sqrt_m": 0.05,
    "odom_sigma_floor_m": 2e-3,
    "odom_sigma_floor_rad": 2e-3,
    "gauge_sigma_m": 1e-2,
    "gauge_sigma_rad": 1e-2,
    # the odometry's scale bias, estimated online by the live tracker from its own smoothed
    # trajectory (swarm_fg.solvers.odomcal; no truth); batch LM is not affected (design notes,
    # "Odometry scale estimated online")
    "odometry_scale_online": True,
    # batch LM starts from the live smoother's result, whose odometry carries those scales (a
    # dead-reckoned start can settle in a wrong minimum on a long real run; design notes, "Batch
    # LM initialised from the live result")
    "batch_init": "live",
    # ... run with a fixed lag of 20 s (each variable starts LM where it left the window): the
    # full smoother's update cost grows with the run (design notes, "The causal smoother that
    # starts batch LM"); that smoother updates once per 3 s, batch_init_update_interval_s's
    # generic default
    "batch_init_lag_s": 20.0,
    # these sigmas were fitted on the calibration window against Vicon: batch's second pass with
    # sigmas learned from its own residuals changes the error by 1-2 % here (landmark mode 0.0564 ->
    # 0.0552 m, relative 0.0554 -> 0.0560 m) at 1.7x the time (design notes, "Sensor sigmas
    # learned from the run's own residuals")
    "learn_sigmas": False,
    # ... and the live tracker's online fit of them (relative mode 0.0940 -> 0.0991 m, landmark
    # 0.0863 -> 0.0850 m)
    "learn_sigmas_every_s": 0.0,
    # iSAM2 relinearizes a pose whose delta exceeds this (m, rad). The generic 0.01 suits the
    # swarm's 1 m sensing range (0.01 rad of heading moves a target 1 cm); this camera sees to
    # 8.6 m, where 0.01 rad is 9 cm, so the tighter 0.003 (1 cm at 3 m; design notes,
    # "Relinearize threshold 0.003 for a long-range camera")
    "relinearize_threshold": 0.003,
    # the camera's errors are correlated over seconds (4 detections a second), which white-noise
    # factors cannot describe (the range-correlation model above covers the landmark ranges only):
    # the landmark-mode marginals are ~6x too small in variance. The reported covariances are
    # scaled by the factor that makes the absolute NEES 2 on the calibration window
    # (swarm_fg.app.covcal; with the defaults above live 13.5 and batch 10.8 there with factor 1:
    # 6.07); the estimate itself does not change. Relative mode keeps 1 (design notes,
    # "Consistency on MRCLAM" and "MRCLAM accuracy")
    "covariance_scale_landmarks": 6.1,
}

_ODOMETRY = "Robot{k}_Odometry.dat"
_MEASUREMENT = "Robot{k}_Measurement.dat"
_TRUTH = "Robot{k}_Groundtruth.dat"
_BARCODES = "Barcodes.dat"
_LANDMARKS = "Landmark_Groundtruth.dat"
_MAX_BAD_LINES = 20


def required_files(robots: Sequence[int] = MRCLAM_ROBOT_SUBJECTS) -> list[str]:
    """File names an MRCLAM run folder must hold."""
    names = [_BARCODES, _LANDMARKS]
    for k in robots:
        names += [_ODOMETRY.format(k=k), _MEASUREMENT.format(k=k), _TRUTH.format(k=k)]
    return names


def truth_files(robots: Sequence[int] = MRCLAM_ROBOT_SUBJECTS) -> list[str]:
    """The ground-truth file names of an MRCLAM run folder (optional: a run without them imports
    without ground truth)."""
    return [_TRUTH.format(k=k) for k in robots]


@dataclass
class ImportStats:
    """What the importer read, kept, dropped and why (counts over the imported window)."""

    folder: str = ""
    window_s: tuple[float, float] = (0.0, math.inf)  #: [start, end) in run time, s
    rows: dict[str, int] = field(default_factory=dict)  #: valid data rows per file (whole file)
    skipped_lines: dict[str, int] = field(default_factory=dict)  #: unparsable lines per file
    bad_lines: list[str] = field(default_factory=list)  #: first few ``file:line: text``
    odometry: int = 0  #: Odometry events emitted
    scans: int = 0  #: Scan events emitted
    ground_truth: int = 0  #: GroundTruth events emitted
    robot_detections: int = 0  #: robot-to-robot detections emitted
    landmark_detections: int = 0  #: robot-to-landmark detections emitted
    self_detections: int = 0  #: detections of the observer's own barcode (kept, as the sensor gave them)
    misread_barcodes: int = 0  #: measurements whose barcode is not in Barcodes.dat (dropped)
    misread_by_barcode: dict[int, int] = field(default_factory=dict)
    unknown_subjects: int = 0  #: barcode maps to a subject that is neither robot nor landmark (dropped)
    invalid_measurements: int = 0  #: non-positive range or |bearing| > pi (dropped)
    before_odometry: int = 0  #: measurements before the observer's first odometry sample (dropped)
    after_odometry: int = 0  #: measurements after the observer's last odometry sample (dropped)
    target_without_odometry: int = 0  #: robot seen outside its own odometry span (dropped)
    odometry_out_of_order: int = 0  #: odometry rows earlier than the row before them (sorted)
    odometry_duplicate_times: int = 0  #: odometry rows superseded by a later row with the same time
    truth_duplicate_times: int = 0  #: Vicon rows with a repeated time (first kept)
    truth_span_s: dict[int, tuple[float, float]] = field(default_factory=dict)  #: per robot, window time
    truth_gaps_s: dict[int, list[tuple[float, float]]] = field(default_factory=dict)
    truth_missing: list[int] = field(default_factory=list)  #: robots whose Groundtruth file is absent

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        d = asdict(self)
        d["window_s"] = [self.window_s[0], None if math.isinf(self.window_s[1]) else self.window_s[1]]
        return d

    def describe(self) -> str:
        """A few lines for users."""
        lines = [
            (
                f"{self.folder}: {self.odometry} odometry, {self.scans} scans "
                f"({self.robot_detections} robot + {self.landmark_detections} landmark detections), "
                f"{self.ground_truth} ground truth"
            ),
            (
                f"dropped: {self.misread_barcodes} misread barcodes, {self.unknown_subjects} unknown subjects, "
                f"{self.invalid_measurements} invalid, {self.before_odometry} before / {self.after_odometry} after "
                f"the observer's odometry, {self.target_without_odometry} of robots without odometry"
            ),
        ]
        if self.truth_missing:
            lines.append(
                "no ground truth"
                + ("" if len(self.truth_missing) == len(MRCLAM_ROBOT_SUBJECTS) else f" for robots {self.truth_missing}")
                + f" ({', '.join(truth_files(self.truth_missing))} missing): the run can be estimated, not scored"
            )
        if self.skipped_lines:
            lines.append("skipped unparsable lines: " + ", ".join(f"{k} {v}" for k, v in self.skipped_lines.items()))
        for rid, (a, b) in sorted(self.truth_span_s.items()):
            gaps = self.truth_gaps_s.get(rid, [])
            lines.append(
                f"robot {rid}: truth {a:.3f}..{b:.3f} s" + (f", {len(gaps)} gaps > {TRUTH_GAP_S} s" if gaps else "")
            )
        return "\n".join(lines)


# --------------------------------------------------------------------------- parsing


def _read_table(path: Path, ncols: int, stats: ImportStats) -> np.ndarray:
    """Rows of ``ncols`` finite numbers from an MRCLAM ``.dat`` file, shape (N, ncols).

    The fast path is numpy's C parser; a file it rejects is parsed line by line, skipping (and
    counting, with ``file:line``) lines that are not ``ncols`` numbers.
    """
    name = path.name
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": handled below
            data = np.loadtxt(path, comments="#", dtype=float, ndmin=2)
        if data.size == 0:
            data = np.empty((0, ncols))
        if data.shape[1] != ncols:
            raise ValueError("column count")
        ok = np.isfinite(data).all(axis=1)
        if not ok.all():
            raise ValueError("non-finite")
    except ValueError:
        data = _read_table_slow(path, ncols, stats)
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    stats.rows[name] = len(data)
    return data


def _read_table_slow(path: Path, ncols: int, stats: ImportStats) -> np.ndarray:
    name = path.name
    rows: list[list[float]] = []
    skipped = 0
    with open(path, encoding="utf-8", errors="replace", newline=None) as f:
        for lineno, line in enumerate(f, 1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            parts = text.split()
            try:
                vals = [float(x) for x in parts]
            except ValueError:
                vals = []
            if len(vals) != ncols or not all(math.isfinite(v) for v in vals):
                skipped += 1
                if len(stats.bad_lines) < _MAX_BAD_LINES:
                    stats.bad_lines.append(f"{name}:{lineno}: {text[:60]}")
                continue
            rows.append(vals)
    if skipped:
        stats.skipped_lines[name] = stats.skipped_lines.get(name, 0) + skipped
        log.warning(
            "%s: skipped %d unparsable line(s), first %s",
            path,
            skipped,
            next((b for b in stats.bad_lines if b.startswith(name + ":")), "?"),
        )
    return np.asarray(rows, dtype=float).reshape(-1, ncols)


def _check_folder(folder: Path) -> None:
    if not folder.exists():
        raise InputError(f"no such folder: {folder}")
    if not folder.is_dir():
        raise InputError(f"{folder} is not a folder (expected an MRCLAM run folder)")
    missing = [n for n in required_files() if not (folder / n).is_file()]
    if len(missing) == len(required_files()):
        raise InputError(
            f"{folder} is not an MRCLAM run (none of Barcodes.dat, Landmark_Groundtruth.dat, "
            "RobotK_Odometry/Measurement/Groundtruth.dat found)"
        )
    missing = [n for n in missing if n not in truth_files()]  # a run without (some) truth is still a run
    if missing:
        raise InputError(f"MRCLAM run {folder} misses {', '.join(missing)}")


def _to_ms(t_s: np.ndarray) -> np.ndarray:
    """Unix seconds (ms resolution) to integer milliseconds, exact."""
    return np.round(t_s * 1000.0).astype(np.int64)


def _sorted_unique(t_ms: np.ndarray, keep: str) -> tuple[np.ndarray, int, int]:
    """Indices that sort ``t_ms`` stably and keep one row per time ("first"/"last"); (idx, n_unsorted, n_dup)."""
    n_unsorted = int(np.count_nonzero(np.diff(t_ms) < 0))
    order = np.argsort(t_ms, kind="stable")
    ts = t_ms[order]
    if keep == "last":
        keep_mask = np.ones(len(ts), bool)
        keep_mask[:-1] = ts[1:] != ts[:-1]
    else:
        keep_mask = np.ones(len(ts), bool)
        keep_mask[1:] = ts[1:] != ts[:-1]
    return order[keep_mask], n_unsorted, int(len(ts) - keep_mask.sum())


def _wrap(a: np.ndarray) -> np.ndarray:
    out = a.copy()
    bad = (out <= -math.pi) | (out > math.pi)
    if bad.any():
        out[bad] = np.remainder(out[bad] + math.pi, 2 * math.pi) - math.pi
        out[bad & (out <= -math.pi)] += 2 * math.pi
    return out


# --------------------------------------------------------------------------- import


def import_mrclam(
    folder: str | os.PathLike[str],
    start_s: float | None = None,
    duration_s: float | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[RunConfig, list[Event], ImportStats]:
    """Read an MRCLAM run folder into a run configuration and a time-ordered event list.

    ``start_s``/``duration_s`` (s, run time: 0 = the run's first row) select the window
    [start, start + duration); the window is shifted to start at t = 0. A robot whose odometry
    began before the window gets an Odometry at t = 0 holding the twist in force then.
    ``progress(step)`` is called once per file read (for a progress bar). Events are ordered by
    time; on equal times odometry before scans before ground truth. Raises InputError for a
    missing folder or file, a folder that is not an MRCLAM run, or an empty window.
    """
    config, (odo, scans, truth, _), stats = _import_streams(folder, start_s, duration_s, progress)
    all_events: list[Event] = [*odo, *scans, *truth]
    t_all = np.array([e.t for e in all_events], dtype=float)
    kind = np.concatenate([np.zeros(len(odo)), np.ones(len(scans)), np.full(len(truth), 2)])
    order = np.lexsort((kind, t_all))
    return config, [all_events[i] for i in order.tolist()], stats


def import_mrclam_run(
    folder: str | os.PathLike[str],
    start_s: float | None = None,
    duration_s: float | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[RunLog, ImportStats]:
    """The same import as :func:`import_mrclam` as a :class:`swarm_fg.io.log.RunLog` (streams
    kept apart, each time-ordered; the odometry's per-robot columns kept for
    :meth:`RunLog.odometry_by_robot`): what the estimators read, without merging and splitting
    ~600k events."""

    config, (odo, scans, truth, columns), stats = _import_streams(folder, start_s, duration_s, progress)
    run = RunLog(config=config, odometry=odo, scans=scans, ground_truth=truth)
    run.set_odometry_columns(columns)
    return run, stats


def _import_streams(
    folder: str | os.PathLike[str],
    start_s: float | None,
    duration_s: float | None,
    progress: Callable[[str], None] | None,
):
    """:func:`import_mrclam`'s work: config, (odometry, scans, ground truth: each time-ordered;
    odometry columns per robot), stats."""
    root = Path(folder)
    _check_folder(root)
    start = float(start_s or 0.0)
    if not (math.isfinite(start) and start >= 0):
        raise InputError(f"--start must be a finite number of seconds >= 0, got {start}")
    if duration_s is not None and not (float(duration_s) > 0):  # (a NaN fails this too; inf means "to the end")
        raise InputError(f"--duration must be > 0 s, got {duration_s}")
    end = math.inf if duration_s is None else start + float(duration_s)
    stats = ImportStats(folder=str(root), window_s=(start, end))
    tick = progress or (lambda _step: None)

    barcodes = _read_table(root / _BARCODES, 2, stats)
    tick(_BARCODES)
    subject_of_barcode: dict[int, int] = {}
    for subj, code in barcodes.astype(np.int64).tolist():
        if code in subject_of_barcode and subject_of_barcode[code] != subj:
            raise InputError(
                f"{root / _BARCODES}: barcode {code} is listed for subjects {subject_of_barcode[code]} and {subj}"
            )
        subject_of_barcode[code] = subj
    missing_robots = [k for k in MRCLAM_ROBOT_SUBJECTS if k not in subject_of_barcode.values()]
    if missing_robots:
        raise InputError(f"{root / _BARCODES} lists no barcode for robot subject(s) {missing_robots}")

    lm_rows = _read_table(root / _LANDMARKS, 5, stats)
    tick(_LANDMARKS)
    landmarks = tuple(Landmark(int(s), float(x), float(y), float(max(sx, sy))) for s, x, y, sx, sy in lm_rows.tolist())
    landmark_ids = {lm.id for lm in landmarks}
    clash = landmark_ids & set(MRCLAM_ROBOT_SUBJECTS)
    if clash:
        raise InputError(f"{root / _LANDMARKS} lists robot subject(s) {sorted(clash)} as landmarks")

    raw_odo: dict[int, np.ndarray] = {}
    raw_meas: dict[int, np.ndarray] = {}
    raw_truth: dict[int, np.ndarray] = {}
    for k in MRCLAM_ROBOT_SUBJECTS:
        raw_odo[k] = _read_table(root / _ODOMETRY.format(k=k), 3, stats)
        tick(_ODOMETRY.format(k=k))
        raw_meas[k] = _read_table(root / _MEASUREMENT.format(k=k), 4, stats)
        tick(_MEASUREMENT.format(k=k))
        if (root / _TRUTH.format(k=k)).is_file():
            raw_truth[k] = _read_table(root / _TRUTH.format(k=k), 4, stats)
        else:
            raw_truth[k] = np.zeros((0, 4))
            stats.truth_missing.append(k)
        tick(_TRUTH.format(k=k))

    firsts = [int(_to_ms(a[:, 0]).min()) for d in (raw_odo, raw_meas, raw_truth) for a in d.values() if len(a)]
    if not firsts:
        raise InputError(f"MRCLAM run {root} holds no data rows")
    epoch_ms = min(firsts)
    run_last_ms = max(int(_to_ms(a[:, 0]).max()) for d in (raw_odo, raw_meas, raw_truth) for a in d.values() if len(a))
    start_ms = epoch_ms + int(round(start * 1000))
    end_ms = math.inf if math.isinf(end) else epoch_ms + int(round(end * 1000))

    def rel(t_ms: np.ndarray) -> np.ndarray:
        return (t_ms - start_ms) / 1000.0

    def in_window(t_ms: np.ndarray) -> np.ndarray:
        return (t_ms >= start_ms) & (t_ms < end_ms)

    # ---- odometry: sorted, one row per time, window (+ the twist in force at its start)
    odo_cols: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    odo_span_ms: dict[int, tuple[int, int]] = {}
    for k in MRCLAM_ROBOT_SUBJECTS:
        a = raw_odo[k]
        t_ms = _to_ms(a[:, 0])
        idx, n_unsorted, n_dup = _sorted_unique(t_ms, keep="last")
        stats.odometry_out_of_order += n_unsorted
        stats.odometry_duplicate_times += n_dup
        t_ms, a = t_ms[idx], a[idx]
        if len(t_ms) == 0:
            continue
        odo_span_ms[k] = (int(t_ms[0]), int(t_ms[-1]))
        w = in_window(t_ms)
        before = np.flatnonzero(t_ms < start_ms)
        if len(before) and t_ms[-1] >= start_ms and not (w.any() and t_ms[w][0] == start_ms):
            held = before[-1]
            w = w.copy()
            w[held] = True
            t_ms = t_ms.copy()
            t_ms[held] = start_ms
        if not (w.any()):
            continue
        odo_cols.append((rel(t_ms[w]), np.full(int(w.sum()), k), a[w, 1], a[w, 2]))

    # ---- measurements -> scans
    scans: list[Scan] = []
    for k in MRCLAM_ROBOT_SUBJECTS:
        a = raw_meas[k]
        if len(a) == 0:
            continue
        t_ms = _to_ms(a[:, 0])
        order = np.argsort(t_ms, kind="stable")
        t_ms, a = t_ms[order], a[order]
        w = in_window(t_ms)
        t_ms, a = t_ms[w], a[w]
        span = odo_span_ms.get(k)
        dets_by_t: dict[int, list[Detection]] = {}
        for tm, code_f, rng, brg in zip(t_ms.tolist(), a[:, 1].tolist(), a[:, 2].tolist(), a[:, 3].tolist()):
            code = int(round(code_f))
            subj = subject_of_barcode.get(code)
            if subj is None:
                stats.misread_barcodes += 1
                stats.misread_by_barcode[code] = stats.misread_by_barcode.get(code, 0) + 1
                continue
            is_robot = subj in MRCLAM_ROBOT_SUBJECTS
            if not is_robot and subj not in landmark_ids:
                stats.unknown_subjects += 1
                continue
            if not (rng > 0.0) or abs(brg) > math.pi:
                stats.invalid_measurements += 1
                continue
            if span is None or tm < span[0]:
                stats.before_odometry += 1
                continue
            if tm > span[1]:
                stats.after_odometry += 1
                continue
            if is_robot and subj != k:
                tspan = odo_span_ms.get(subj)
                if tspan is None or not (tspan[0] <= tm <= tspan[1]):
                    stats.target_without_odometry += 1
                    continue
            t_rel = (tm - start_ms) / 1000.0
            dets_by_t.setdefault(tm, []).append(Detection(t_rel, rng, brg, subj, None))
            if is_robot:
                stats.robot_detections += 1
                stats.self_detections += subj == k
            else:
                stats.landmark_detections += 1
        for tm, dets in dets_by_t.items():
            scans.append(Scan((tm - start_ms) / 1000.0, k, tuple(dets)))

    # ---- ground truth
    truth_cols: list[tuple[np.ndarray, ...]] = []
    for k in MRCLAM_ROBOT_SUBJECTS:
        a = raw_truth[k]
        t_ms = _to_ms(a[:, 0]) if len(a) else np.empty(0, np.int64)
        idx, _, n_dup = _sorted_unique(t_ms, keep="first")
        stats.truth_duplicate_times += n_dup
        t_ms, a = t_ms[idx], a[idx]
        w = in_window(t_ms)
        t_ms, a = t_ms[w], a[w]
        if len(t_ms) == 0:
            continue
        t = rel(t_ms)
        stats.truth_span_s[k] = (float(t[0]), float(t[-1]))
        gap = np.flatnonzero(np.diff(t) > TRUTH_GAP_S)
        if len(gap):
            stats.truth_gaps_s[k] = [(float(t[i]), float(t[i + 1])) for i in gap]
        truth_cols.append((t, np.full(len(t), k), a[:, 1], a[:, 2], _wrap(a[:, 3])))

    # ---- streams, each time-ordered (robots interleaved; a stable sort keeps a robot's order)
    # (the event objects are created only when something reads them: the estimators take the
    # odometry columns, and ~600k objects cost more than a batch's odometry integration)
    def by_time(cols: list[tuple[np.ndarray, ...]], names: tuple[str, ...], make) -> LazyEvents:
        if not cols:
            return LazyEvents(0, list)
        merged = [np.concatenate(c) for c in zip(*cols)]
        order = np.argsort(merged[0], kind="stable")
        ordered = [c[order] for c in merged]
        return LazyEvents(
            len(order), lambda: list(map(make, *(c.tolist() for c in ordered))), columns=dict(zip(names, ordered))
        )

    odo_events = by_time(odo_cols, ("t", "robot", "v_mps", "omega_radps"), Odometry)
    truth_events = by_time(truth_cols, ("t", "robot", "x_m", "y_m", "theta_rad"), GroundTruth)
    scans.sort(key=lambda e: e.t)
    if not (odo_events or scans or truth_events):
        raise InputError(f"MRCLAM run {root}: the window [{start}, {end}) s holds no data")
    stats.odometry, stats.scans, stats.ground_truth = len(odo_events), len(scans), len(truth_events)

    t_max = max([float(c[0][-1]) for c in (*odo_cols, *truth_cols) if len(c[0])] + [s_.t for s_ in scans[-1:]])
    # a window that runs past the run's last row lasts to that row (not the length asked for)
    window_end = float(t_max) if math.isinf(end) or run_last_ms < end_ms else end - start
    config = RunConfig(
        robots=tuple(RobotInfo(k, None, None, 0.0, -2.0, MRCLAM_WHEEL_BASE_M) for k in MRCLAM_ROBOT_SUBJECTS),
        landmarks=landmarks,
        source="mrclam",
        scenario=root.name,
        seed=None,
        duration_s=window_end,
        params={
            "dataset": root.name,
            "epoch_unix_s": start_ms / 1000.0,
            "run_epoch_unix_s": epoch_ms / 1000.0,
            "window_start_s": start,
            "barcodes": {str(s): c for c, s in sorted(subject_of_barcode.items(), key=lambda kv: kv[1])},
            "landmark_std_m": {str(int(s)): [float(sx), float(sy)] for s, _, _, sx, sy in lm_rows.tolist()},
            "truth_span_s": {str(k): list(v) for k, v in stats.truth_span_s.items()},
            "truth_gaps_s": {str(k): [list(g) for g in v] for k, v in stats.truth_gaps_s.items()},
            "truth_missing": list(stats.truth_missing),
            "odometry_span_s": {
                str(k): [(a - start_ms) / 1000.0, (b - start_ms) / 1000.0] for k, (a, b) in odo_span_ms.items()
            },
            "sensor": {"fov_rad": [-0.6, 0.6], "range_m": [0.9, 8.6]},
            "estimator_defaults": dict(MRCLAM_ESTIMATOR_DEFAULTS),
        },
    )
    log.info("%s", stats.describe())
    odo_by_robot = {int(r[0]): (t, v, om) for t, r, v, om in odo_cols if len(t)}
    return config, (odo_events, scans, truth_events, odo_by_robot), stats
