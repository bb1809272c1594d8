"""The simulator's stage modules and their public kernel API."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import optics.simulator as sim

OPTICS = Path(__file__).resolve().parents[2] / "optics"  # the package, not tests/optics


def test_simulator_re_exports_the_stage_modules_own_public_objects():
    """``optics.simulator`` composes the stages: every public name it offers is the stage
    module's own object under its own name (no ``public = _private`` aliases), defined in
    the module the docs name for that stage."""
    home = {
        "OpticsSettings": "optics.settings",
        "Illumination": "optics.illumination",
        "detector_weight": "optics.weights",
        "BlurredProfiles": "optics.weights",
        "band_weights_y": "optics.weights",
        "shield_visibility": "optics.weights",
        "visibility_blur": "optics.weights",
        "prepare": "optics.fast",
        "signals_from_prepared": "optics.fast",
        "PreparedViews": "optics.fast",
        "Electronics": "optics.electronics",
        "apply_electronics": "optics.electronics",
        "simulate": "optics.simulator",
    }
    for name in sim.__all__:
        obj = getattr(sim, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert obj.__name__ == name, f"optics.simulator.{name} is an alias of {obj.__name__}"
            assert obj.__module__ == home.get(name, obj.__module__), (name, obj.__module__)
    for path in OPTICS.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Name):
                tgt = [t.id for t in node.targets if isinstance(t, ast.Name)]
                assert not (
                    node.value.id.startswith("_") and any(not t.startswith("_") for t in tgt)
                ), f"{path.name}: public alias {tgt} = {node.value.id}"


def test_optics_imports_nothing_else_of_ours():
    ours = {"scenes", "mask_fab", "codesign", "odometry"}
    for path in OPTICS.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods = [node.module]
            for m in mods:
                assert m.split(".")[0] not in ours, f"{path.name} imports {m}"
