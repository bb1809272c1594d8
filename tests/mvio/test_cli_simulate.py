import numpy as np
import torch

from mvio.cli import main


def test_simulate_builtin_and_image_file(tmp_path):
    out = tmp_path / "s.npz"
    png = tmp_path / "s.png"
    rc = main(
        [
            "simulate",
            "--texture",
            "gravel",
            "--duration-s",
            "0.5",
            "--speed-m-s",
            "0.3",
            "--out",
            str(out),
            "--plot",
            str(png),
        ]
    )
    assert rc == 0 and png.stat().st_size > 10_000
    with np.load(out) as z:
        assert z["detectors"].shape == (500, 4) and z["t"].shape == (500,)
        np.testing.assert_allclose(z["s_cos"], z["detectors"][:, 0] - z["detectors"][:, 1])
        np.testing.assert_allclose(z["s_sin"], z["detectors"][:, 2] - z["detectors"][:, 3])
        assert 0.3 < z["detectors"].mean() < 3.2  # volts in the ADC range
    # an image file (the plot itself), with its physical scale
    out2 = tmp_path / "s2.npz"
    traj = tmp_path / "t.csv"
    traj.write_text(
        "t,x,y,yaw,h\n" + "".join(f"{i / 1000},{0.2 * i / 1000},0,0,0.06\n" for i in range(200))
    )
    assert (
        main(
            [
                "simulate",
                "--texture",
                str(png),
                "--texture-scale-m-per-px",
                "0.001",
                "--trajectory",
                str(traj),
                "--out",
                str(out2),
            ]
        )
        == 0
    )
    with np.load(out2) as z:
        assert z["detectors"].shape == (200, 4)


def test_simulate_bad_inputs_exit_2(tmp_path, capsys):
    bad = tmp_path / "t.csv"
    bad.write_text("t,x,y\n0,0,0\n")
    assert main(["simulate", "--trajectory", str(bad), "--out", str(tmp_path / "o.npz")]) == 2
    assert "missing column" in capsys.readouterr().err
    assert main(["simulate", "--texture", "marble", "--out", str(tmp_path / "o.npz")]) == 2
    assert not (tmp_path / "o.npz").exists()
    assert main(["simulate", "--device", "tpu9", "--out", str(tmp_path / "o.npz")]) == 2
    assert "'tpu9' is not a torch device" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert main(["simulate", "--device", "cuda", "--out", str(tmp_path / "o.npz")]) == 2
        assert "CUDA is not available" in capsys.readouterr().err
    assert not (tmp_path / "o.npz").exists()
