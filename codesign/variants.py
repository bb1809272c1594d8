"""The variants of the ablation tables: Table I's rows (:data:`VARIANTS`), Table II's height
ranges, and the config of each (variant, seed[, height range]) cell (:func:`seeded_config`,
whose :func:`codesign.cells.cell_hash` names the cell's folder)."""

from __future__ import annotations

from optics.masks import FIXED_GABOR, Mask

from .config import Config

TEST_ERR = "test_err_m_s"
"""Key of a cell's per-window test errors (prediction - target, m/s; ablation and curve
cells alike), in the order of the data set's test windows, drawn with the run's seeded
evaluation noise (the draws of its own test evaluation)."""

VARIANTS: dict[str, dict] = {
    "learned_gabor": {"label": "Learned Gabors (ours)", "kind": "gabor", "learnable": True},
    "fixed_gabor": {"label": "Fixed Gabors", "kind": "gabor", "learnable": False},
    "freeform": {"label": "Freeform", "kind": "freeform", "learnable": True},
    "no_sine": {"label": "No sine masks", "kind": "gabor_single_pair", "learnable": True},
    "no_envelope": {
        "label": "No Gaussian envelope",
        "kind": "gabor_no_envelope",
        "learnable": True,
    },
    "analytic": {"label": "Analytical decoder", "kind": "gabor", "learnable": False},
    "streaming": {
        "label": "Streaming GRU decoder",
        "kind": "gabor",
        "learnable": True,
        "decoder": "streaming",
    },
}
HEIGHT_RANGES = (0.0, 0.10, 0.25, 0.50)
# the provenance of a cell written before cells recorded the machine and threads that
# computed them
NOT_RECORDED = "not recorded"
TABLES = ("ablation", "height")


def variant_config(cfg: Config, key: str, height_range: float | None = None) -> Config:
    v = VARIANTS[key]
    kw = {"kind": v["kind"], "learnable": v["learnable"], "init": ""}
    if key in ("fixed_gabor", "analytic"):
        kw.update(xi0=FIXED_GABOR.xi0, sigma=FIXED_GABOR.sigma, alpha=FIXED_GABOR.alpha)
    c = cfg.with_section("mask", **kw).replace(decoder=v.get("decoder", cfg.decoder))
    if height_range is not None:
        c = c.with_section(
            "data", height_range_frac=height_range, test_height_range_frac=height_range
        )
    return c.replace(name=f"{cfg.name}/{key}")


def band_mask(kind: str, cfg: Config) -> Mask:
    if kind == "freeform":
        return Mask.freeform(cfg.mask.freeform_pixels, seed=cfg.seed)
    return Mask(FIXED_GABOR)


def seeded_config(cfg: Config, key: str, seed: int, height_range: float | None = None) -> Config:
    """The config of one (variant, seed) cell: the seed changes the initialisation, batch
    order, reversal flags, dropout and electronics noise; the data seed stays ``cfg``'s."""
    c = variant_config(cfg, key, height_range).replace(seed=seed)
    return c.with_section("data", seed=cfg.data_seed)


def range_names(height_ranges) -> list[str]:
    return [f"{q:g}" for q in height_ranges]
