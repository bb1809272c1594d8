"""The paper's published figures, for side-by-side tables (arXiv 2605.19990).

Only numbers printed in the paper are here, each with the table it comes from; nothing is
derived. Keys follow :data:`codesign.variants.VARIANTS` and :data:`codesign.variants.HEIGHT_RANGES`
so that a measured row and the paper's row meet by name.

Conditions of Tables I and II (Sec. V-A/B): h_nom = 20 cm, inter-detector distance 1.9 cm,
detector field of view 70 deg, TartanGround trajectories (speeds up to +-5 m/s) over Matador
textures, 70/10/20 split, 100 epochs of Adam 1e-4 at batch 32.
"""

from __future__ import annotations

ARXIV = "2605.19990"
CITATION = f"arXiv {ARXIV}"

TABLE_I_RMSE_M_S: dict[str, float] = {
    "learned_gabor": 0.054,
    "fixed_gabor": 0.076,
    "freeform": 0.147,
    "no_sine": 1.988,
    "no_envelope": 1.910,
    "analytic": 1.118,
}
"""Table I ("Ablation on Mask Designs and System Components"): speed RMSE, m/s."""

TABLE_I_MAE_M_S: dict[str, float] = {
    "learned_gabor": 0.034,
    "fixed_gabor": 0.052,
    "freeform": 0.101,
    "no_sine": 1.651,
    "no_envelope": 1.500,
    "analytic": 0.743,
}
"""Table I: speed MAE, m/s."""

TABLE_II_RMSE_M_S: dict[str, dict[str, float]] = {
    "0": {"0": 0.054, "0.1": 0.070, "0.25": 0.266, "0.5": 1.542},
    "0.1": {"0": 0.050, "0.1": 0.054, "0.25": 0.063, "0.5": 1.154},
    "0.25": {"0": 0.048, "0.1": 0.050, "0.25": 0.056, "0.5": 1.259},
    "0.5": {"0": 0.071, "0.1": 0.071, "0.25": 0.075, "0.5": 0.088},
}
"""Table II ("Speed RMSE as height deviates from h_nom = 20 cm"): rows the training height
range, columns the test range, as fractions of h_nom (keys formatted with ``:g``), m/s."""

TABLE_III_DRIFT_PCT: dict[str, dict[str, float]] = {
    "encoders": {"indoor": 25.60, "outdoor": 30.25},
    "encoders_imu": {"indoor": 1.62, "outdoor": 1.37},
    "ours_1000hz": {"indoor": 0.60, "outdoor": 0.62},
}
"""Table III ("Minimalist Odometry Performance", real robot): endpoint drift, % of distance
(mean over runs)."""

TABLE_III_ATE_M: dict[str, dict[str, float]] = {
    "encoders": {"indoor": 9.75, "outdoor": 14.09},
    "encoders_imu": {"indoor": 0.75, "outdoor": 0.74},
    "ours_1000hz": {"indoor": 0.28, "outdoor": 0.42},
}
"""Table III: absolute trajectory error, m (mean over runs)."""
