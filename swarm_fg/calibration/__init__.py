"""Sensor calibration: range power-law fits, noise characterisation, calibration files.

Fits are pure functions (arrays in, parameters out): :mod:`.range_fit`, :mod:`.noise`;
:mod:`.sensor_fit` fits a range-dependent Student-t sensor model on a run with landmarks and truth (MRCLAM).
Files: :mod:`.sweep` reads calibration sweeps (CSV), :mod:`.files` reads/writes calibration
TOML files and applies them to a :class:`~swarm_fg.core.events.RunConfig`. Figures: :mod:`.plots`.
"""

from .files import (
    CalibrationFile,
    apply_calibration,
    load_calibration,
    load_calibration_file,
    range_law_for,
    save_calibration,
)
from .noise import NoiseCharacterisation, characterise_noise, huber_minimax_k, pair_samples, robust_sigma
from .range_fit import PowerLawFit, fit_power_law, fit_power_law_points
from .range_sweep import Sweep, read_sweep_csv
from .sensor_fit import SensorFit, fit_sensor_model

__all__ = [
    "CalibrationFile",
    "apply_calibration",
    "load_calibration",
    "load_calibration_file",
    "range_law_for",
    "save_calibration",
    "NoiseCharacterisation",
    "characterise_noise",
    "huber_minimax_k",
    "pair_samples",
    "robust_sigma",
    "PowerLawFit",
    "fit_power_law",
    "fit_power_law_points",
    "Sweep",
    "read_sweep_csv",
    "SensorFit",
    "fit_sensor_model",
]
