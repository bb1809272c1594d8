"""common.io: the frozen seeds and atomic figures (its locks and atomic writes are tested
where they guard outputs: tests/mvio/test_bad_inputs.py, tests/codesign/test_run_loader.py)."""

import pytest


def test_derive_seed_is_frozen_and_in_range():
    """The seeds behind every measured figure: frozen values (a change of the hash would move
    every data set and render), the bits bound, and a clear error for a bad bound."""
    from common.io import derive_seed

    assert derive_seed(0, 3, "windows") == 4183284912221298962  # codesign data windows
    assert derive_seed("grad", 7, 2, bits=64) == 18126070682895658191  # > 2**63: unsigned
    assert derive_seed("grad", 7, 2) == 18126070682895658191 % 2**63
    assert derive_seed(0, 3, "windows") != derive_seed(0, 4, "windows")
    assert all(0 <= derive_seed(i, bits=5) < 32 for i in range(50))
    with pytest.raises(ValueError, match="bits must be an integer in \\[1, 64\\], got 65"):
        derive_seed(1, bits=65)


def test_save_figure_atomic_keeps_old_file_on_failure(tmp_path):
    """A PNG on success; a failing savefig leaves the previous image and no partial file."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.io import save_figure_atomic

    path = tmp_path / "fig.png"
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    save_figure_atomic(fig, path, dpi=50)
    good = path.read_bytes()
    assert good[:8] == b"\x89PNG\r\n\x1a\n"
    assert not plt.get_fignums()  # closed
    fig2, _ = plt.subplots()
    with pytest.raises(ValueError):
        save_figure_atomic(fig2, path, format="no-such-format")
    assert path.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.png"]
