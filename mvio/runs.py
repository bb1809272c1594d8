"""A trained run as the mask tools need it: the one join of :func:`codesign.run.load_run`
with :class:`mask_fab.export.TrainedDesign` (``mvio check-mask/export-mask --run``, the
demo's masks step)."""

from __future__ import annotations

from pathlib import Path

from codesign.run import fab_speed_decoder, load_run
from codesign.run_folder import MASK_FILE
from mask_fab.export import Design, TrainedDesign


def trained_design(run_dir: str | Path) -> TrainedDesign:
    """The run's masks and geometry, and its decoder as the Monte Carlo speed decoder.

    Raises:
        codesign.run.RunLoadError: the folder is not a loadable run (names the file).
    """
    r = load_run(run_dir)
    return TrainedDesign(
        design=Design(r.masks, r.geometry, str(r.run_dir / MASK_FILE)),
        decoder=fab_speed_decoder(r.decoder),
        decoder_name=(
            f"{r.decoder.label} of {r.name} (checkpoint sha256 {r.checkpoint_sha256[:12]})"
        ),
        window_samples=int(r.decoder.window_samples),
    )
