"""The causal streaming decoder (issue 16): its update, training, ONNX and NumPy forms."""

import json
import math

import numpy as np
import onnx
import pytest
import tomllib
import torch

from codesign import stream_ref as R
from codesign.config import ConfigError, load_config, loads_config
from codesign.inference import RunDecoder, run_decoder
from codesign.onnx_export import (
    OPSET,
    OrtDecoder,
    export_streaming,
    export_tcn,
    graph_cost,
    quantize_onnx,
)
from codesign.run import heldout_windows, load_run, load_run_decoder
from codesign.streaming import (
    StreamingDecoder,
    StreamingSettings,
    bank_features,
    bank_products,
    dc_track,
    features,
)
from codesign.tcn import TCN, TCNSettings
from codesign.train import train
from codesign.variants import variant_config
from mvio.cli import main as mvio


def _quadrature(n=400, b=3, seed=0, offset=0.0):
    """(b, 2, n) noisy quadrature pairs of different rates and amplitudes, volts."""
    g = np.random.default_rng(seed)
    t = np.arange(n)
    w = g.uniform(0.05, 0.3, (b, 1))
    amp = g.uniform(0.005, 0.05, (b, 1))
    x = np.stack([amp * np.cos(w * t), -amp * np.sin(w * t)], axis=1)
    return (x + 1e-3 * g.standard_normal(x.shape) + offset).astype(np.float32)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    cfg = load_config("tiny").replace(decoder="streaming")
    # a second lag: the ONNX, NumPy and stream checks below cover the lagged bank and its
    # z history in the state (lag 1 alone is the same code with one lag)
    cfg = cfg.with_section("streaming", hidden=16, head_hidden=8, bank_lags=(1, 4))
    cfg = cfg.with_section("train", epochs=1)
    out = tmp_path_factory.mktemp("stream") / "run"
    train(cfg, out, progress=False)
    return out


@pytest.fixture(scope="module")
def heldout(run):
    return heldout_windows(run)


@pytest.fixture(scope="module")
def onnx_files(run, tmp_path_factory):
    d = tmp_path_factory.mktemp("onnx")
    fp, q = d / "decoder.onnx", d / "decoder.int8.onnx"
    assert mvio(["export-decoder", "--run", str(run), "--out", str(fp), "--int8", str(q)]) == 0
    return fp, q


def test_dc_tracker_is_its_recursion_and_closed_form():
    a = 0.05
    x = torch.from_numpy(_quadrature(n=300, offset=0.02)).double()
    m0 = torch.tensor([[0.01, -0.02]] * 3, dtype=torch.float64)
    m = dc_track(x, a, m0, block=64)
    ref = torch.empty_like(x)
    prev = m0
    for t in range(x.shape[-1]):
        prev = prev + a * (x[..., t] - prev)
        ref[..., t] = prev
    assert torch.allclose(m, ref, atol=1e-12)
    # a constant c from zero: m_t = c (1 - (1 - a)^(t + 1))
    c = torch.full((1, 2, 300), 0.7, dtype=torch.float64)
    closed = 0.7 * (1 - (1 - a) ** torch.arange(1, 301, dtype=torch.float64))
    assert torch.allclose(dc_track(c, a, torch.zeros(1, 2, dtype=torch.float64))[0, 0], closed)


def test_quadrature_bank_gives_the_phase_step_and_full_coherence():
    """A pure tone z = A e^(i w t): every leaky sum of z conj(z_prev) points along e^(i w)
    exactly; its coherence |P| / E tends to 1 and E to A^2."""
    s = StreamingSettings(bank_taus_s=(0.005, 0.02))
    w, A, T = 0.15, 2.0, 400
    t = torch.arange(T, dtype=torch.float64)
    z = torch.stack([A * torch.cos(w * t), A * torch.sin(w * t)], dim=-1)[None]
    z_prev = torch.cat([torch.zeros(1, 1, 2, dtype=torch.float64), z[:, :-1]], dim=1)
    prods = bank_products(z, [z_prev], 2).transpose(1, 2)
    bank = dc_track(prods, s.bank_alphas, torch.zeros(1, 6, dtype=torch.float64)).transpose(1, 2)
    u = bank_features(z, bank, 2)[0]  # [z (2), cos (2), sin (2), coherence (2), log E (2)]
    assert torch.allclose(u[1:, 2:4], torch.full((T - 1, 2), math.cos(w), dtype=torch.float64))
    assert torch.allclose(u[1:, 4:6], torch.full((T - 1, 2), math.sin(w), dtype=torch.float64))
    assert torch.allclose(u[-1, 6:8], torch.ones(2, dtype=torch.float64), atol=1e-3)
    assert torch.allclose(
        u[-1, 8:], torch.full((2,), 0.1 * math.log(A * A + 1e-6), dtype=torch.float64), atol=1e-4
    )


def test_lagged_bank_gives_l_phase_steps_and_the_envelope_correlation():
    """At lag l a tone's leaky sums point along e^(i w l), coherent; a tone whose amplitude
    is a slowly turning envelope A_t (a texture crossing the mask) has coherence
    sum A_t A_(t-l) / sum A_t^2 at lag l, below 1 and falling with l: its log is the
    feature that carries the envelope's crossing time."""
    s = StreamingSettings(bank_taus_s=(0.02, 10.0), bank_lags=(1, 5, 20))
    w, T = 0.1, 3000
    t = torch.arange(T, dtype=torch.float64)
    env = 1.0 + 0.8 * torch.sin(2 * math.pi * t / 200.0)
    for amp, coherent in ((torch.full_like(t, 2.0), True), (env, False)):
        z = torch.stack([amp * torch.cos(w * t), amp * torch.sin(w * t)], dim=-1)[None]
        lagged = [
            torch.cat([torch.zeros(1, lag, 2, dtype=z.dtype), z[:, :-lag]], 1) for lag in (1, 5, 20)
        ]
        prods = bank_products(z, lagged, 2).transpose(1, 2)
        bank = dc_track(prods, s.bank_alphas, torch.zeros(1, 14, dtype=z.dtype)).transpose(1, 2)
        u = bank_features(z, bank, 2, 3)[0, -1]  # [z, lag 1 (4 x 2), lag 5 (4 x 2), lag 20 (4 x 2)]
        assert u.shape == (2 + 4 * 2 * 3,)
        for j, lag in enumerate((1, 5, 20)):
            o = 2 + 8 * j
            assert torch.allclose(u[o : o + 2], torch.full((2,), math.cos(w * lag), dtype=z.dtype))
            assert torch.allclose(
                u[o + 2 : o + 4], torch.full((2,), math.sin(w * lag), dtype=z.dtype)
            )
        # tau 10 s: nearly the plain sums over the whole tone (weights within 30 %)
        coh = [u[2 + 8 * j + 5].item() for j in range(3)]
        if coherent:
            assert coh == pytest.approx([1.0, 1.0, 1.0], abs=1e-2)
            assert u[2 + 8 * 2 + 7].item() == pytest.approx(0.0, abs=2e-3)  # 0.1 log c
        else:
            a = env.numpy()
            ref = [float((a[lag:] * a[:-lag]).sum() / (a**2).sum()) for lag in (1, 5, 20)]
            assert coh == pytest.approx(ref, abs=1e-2)
            assert coh[0] > coh[1] > coh[2] and coh[2] < 0.97
            assert u[2 + 8 * 2 + 7].item() == pytest.approx(0.1 * math.log(coh[2]), abs=1e-6)


def test_quadrature_front_end_gives_the_phase_step():
    s = StreamingSettings(frontend="quadrature")
    w = 0.2
    t = torch.arange(50, dtype=torch.float64)
    z = torch.stack([3 * torch.cos(w * t), 3 * torch.sin(w * t)], dim=-1)
    u = features(s, z[1:], z[:-1])
    assert torch.allclose(u[:, 2], torch.full((49,), math.cos(w), dtype=torch.float64))
    assert torch.allclose(u[:, 3], torch.full((49,), math.sin(w), dtype=torch.float64))
    assert torch.allclose(u[:, 4], torch.full((49,), 0.1 * math.log(9 + 1e-6), dtype=torch.float64))


@pytest.mark.parametrize(
    "frontend,lags",
    [
        ("quadrature_bank", (1,)),
        ("quadrature_bank", (1, 3, 16)),
        ("quadrature", (1,)),
        ("raw", (1,)),
    ],
)
def test_step_by_step_is_the_window_run(frontend, lags):
    torch.manual_seed(0)
    dec = StreamingDecoder(
        StreamingSettings(frontend=frontend, hidden=24, bank_lags=lags),
        input_scale=40.0,
        speed_scale=0.4,
    ).eval()
    x = torch.from_numpy(_quadrature(n=500, offset=0.01))
    with torch.no_grad():
        sp, lv, st = dec.run(x)
        last_sp, last_lv = dec(x)
        state = dec.initial_state(x.shape[0])
        for t in range(x.shape[-1]):
            s, v, state = dec.step(x[:, :, t], state)
            assert torch.allclose(s, sp[:, t], atol=1e-6) and torch.allclose(v, lv[:, t], atol=1e-5)
        # continuing a stream from a carried state is the run over the concatenation
        sp2, _, _ = dec.run(x[:, :, 250:], dec.run(x[:, :, :250])[2])
    assert torch.allclose(state, st, atol=1e-5)
    assert torch.equal(last_sp, sp[:, -1]) and torch.equal(last_lv, lv[:, -1])
    assert torch.allclose(sp2, sp[:, 250:], atol=1e-6)
    assert sp.abs().max() > 1e-4  # not a trivially zero output


def test_feature_norm_standardises_the_training_features():
    torch.manual_seed(0)
    dec = StreamingDecoder(StreamingSettings(hidden=8), input_scale=40.0, speed_scale=0.4)
    x = torch.from_numpy(_quadrature(n=600, b=4))
    dec.fit_feature_norm(x)
    seen = []
    dec.gru.register_forward_hook(lambda mod, inp, out: seen.append(inp[0]))
    with torch.no_grad():
        dec(x)
    v = seen[0].reshape(-1, dec.settings.n_features).double()
    assert torch.allclose(v.mean(0), torch.zeros_like(v[0]), atol=1e-4)
    assert torch.allclose(v.std(0), torch.ones_like(v[0]), atol=1e-3)


def test_supervision_samples_and_the_training_options():
    assert StreamingSettings().supervision_ends(1000, 100) == (999,)
    s = StreamingSettings(supervise_every_s=0.1, supervise_from_s=0.3)
    assert s.supervision_ends(1000, 100) == (399, 499, 599, 699, 799, 899, 999)
    # never before a full target span, always the last sample
    assert StreamingSettings(supervise_every_s=0.05, supervise_from_s=0.0).supervision_ends(
        300, 100
    ) == (99, 149, 199, 249, 299)
    assert StreamingSettings(supervise_every_s=0.1, supervise_from_s=5.0).supervision_ends(
        1000, 100
    ) == (999,)
    for kw, msg in (
        ({"supervise_every_s": -0.1}, "supervise_every_s"),
        ({"supervise_from_s": 11.0}, "supervise_from_s"),
        ({"lr": -1e-3}, "lr must be >= 0"),
        ({"lr": math.nan}, "lr must be >= 0"),
        ({"mask_lr": -1e-2}, "mask_lr must be >= 0"),
    ):
        with pytest.raises(ValueError, match=msg):
            StreamingSettings(**kw)
    # at their defaults these settings leave a cell's identity (content hash) as it was
    # before they existed; set, they are part of it
    base = variant_config(load_config("tiny"), "streaming")
    keys = set(tomllib.loads(base.identity())["streaming"])
    inert = {"supervise_every_s", "supervise_from_s", "lr", "mask_lr"}
    assert keys.isdisjoint(inert) and "hidden" in keys
    c = base.with_section("streaming", supervise_every_s=0.1, lr=3e-3, mask_lr=1e-2)
    table = tomllib.loads(c.identity())["streaming"]
    assert (table["supervise_every_s"], table["supervise_from_s"], table["lr"]) == (0.1, 0.3, 3e-3)
    assert table["mask_lr"] == 1e-2


@pytest.mark.slow
def test_supervision_inside_the_window_and_its_own_learning_rate(tmp_path):
    """A streaming run with supervision every 0.02 s trains (its targets inside the window
    line up with the decoder's outputs at those samples), its decoder gets [streaming] lr
    and its masks [streaming] mask_lr."""
    cfg = load_config("tiny").replace(decoder="streaming")
    cfg = cfg.with_section(
        "streaming",
        hidden=8,
        head_hidden=4,
        lr=4e-3,
        mask_lr=5e-3,
        supervise_every_s=0.02,
        supervise_from_s=0.9,
    )
    cfg = cfg.with_section("train", epochs=1, lr_decay=1.0, log_every=1, mse_warmup_steps=0)
    res = train(cfg, tmp_path / "run", progress=False, stop_after_steps=1, evaluate_test=False)
    rows = (tmp_path / "run" / "log.csv").read_text().splitlines()
    head = rows[0].split(",")
    row = dict(zip(head, rows[1].split(",")))
    assert float(row["lr"]) == pytest.approx(4e-3)
    assert float(row["mask_lr"]) == pytest.approx(5e-3)
    dec = res.model.tcn.eval()
    x = torch.from_numpy(_quadrature(n=1000, b=2))
    ends = cfg.streaming.supervision_ends(1000, 100)
    assert ends == (919, 939, 959, 979, 999)
    with torch.no_grad():
        sp, lv, _ = dec.run(x)
        sp_e, lv_e = dec(x, ends)
        sp_1, _ = dec(x)
    assert sp_e.shape == (2, 5) and torch.equal(sp_e, sp[:, list(ends)])
    assert torch.equal(lv_e, lv[:, list(ends)]) and torch.equal(sp_1, sp[:, -1])


def test_decoder_option_is_validated_and_round_trips():
    assert load_config("quick").decoder == "tcn"
    with pytest.raises(ConfigError, match="decoder must be one of.*'gru'"):
        loads_config('decoder = "gru"\n')
    with pytest.raises(ConfigError, match="hidden"):
        loads_config('decoder = "streaming"\n[streaming]\nhidden = 1000\n')
    with pytest.raises(ConfigError, match="unknown key"):
        loads_config("[streaming]\nunits = 8\n")
    c = loads_config('decoder = "streaming"\n[streaming]\nfrontend = "raw"\nhidden = 12\n')
    back = loads_config(c.dumps())
    assert back == c and back.decoder == "streaming" and back.streaming.hidden == 12
    assert variant_config(load_config("tiny"), "streaming").decoder == "streaming"
    assert variant_config(load_config("tiny"), "learned_gabor").decoder == "tcn"


@pytest.mark.slow
def test_streaming_run_reproduces_its_metrics_through_onnx(run, heldout, onnx_files):
    """The run trains with decoder = 'streaming'; its ONNX graph, stepped sample by sample
    over the held-out windows, gives metrics.json's test RMSE."""
    m = json.loads((run / "metrics.json").read_text())
    assert m["decoder"] == "streaming"
    w, target = heldout
    sp, _ = OrtDecoder(onnx_files[0]).run(w)
    rmse = float(np.sqrt(np.mean((sp[:, -1].astype(np.float64) - target) ** 2)))
    assert rmse == pytest.approx(m["test"]["rmse_m_s"], rel=1e-4)


@pytest.mark.slow
def test_onnx_matches_pytorch_sample_by_sample(run, heldout, onnx_files):
    dec = load_run_decoder(run).tcn
    ort = OrtDecoder(onnx_files[0])
    w = heldout[0]
    state_t = dec.initial_state(w.shape[0])
    state_o = np.zeros((w.shape[0], dec.settings.state_size), np.float32)
    worst = 0.0
    with torch.no_grad():
        for t in range(w.shape[2]):
            s_t, v_t, state_t = dec.step(torch.from_numpy(w[:, :, t]), state_t)
            s_o, v_o, state_o = ort.step(w[:, :, t], state_o)
            worst = max(
                worst,
                float(np.abs(s_o - s_t.numpy()).max()),
                float(np.abs(v_o - v_t.numpy()).max()),
                float(np.abs(state_o - state_t.numpy()).max()),
            )
    assert worst <= 1e-5


@pytest.mark.slow
def test_numpy_reference_equals_onnx_sample_by_sample(run, heldout, onnx_files):
    dec = load_run_decoder(run).tcn
    w = heldout[0]
    for weights, path in (
        (dec.weights(), onnx_files[0]),
        (R.quantized(dec.weights()), onnx_files[1]),
    ):
        ort = OrtDecoder(path)
        c = dec.constants()
        s_r = np.zeros((w.shape[0], c.state_size), np.float32)
        s_o = s_r.copy()
        for t in range(w.shape[2]):
            a_r, b_r, s_r = R.step(weights, c, w[:, :, t], s_r)
            a_o, b_o, s_o = ort.step(w[:, :, t], s_o)
            np.testing.assert_allclose(a_r, a_o, atol=1e-6)
            np.testing.assert_allclose(b_r, b_o, atol=1e-5)
            np.testing.assert_allclose(s_r, s_o, atol=1e-5)


@pytest.mark.slow
def test_stream_is_causal_and_its_last_sample_is_predict(run, heldout):
    dec = load_run_decoder(run)
    w = heldout[0]
    sp, lv = dec.stream(w[0, 0], w[0, 1])
    p_sp, p_lv = dec.predict(w[:1])
    assert sp.shape == (w.shape[2],) and lv.shape == sp.shape
    assert sp[-1] == pytest.approx(p_sp[0], abs=1e-6) and lv[-1] == pytest.approx(p_lv[0], abs=1e-5)
    # causal: changing the future leaves the past unchanged
    fut = w[0].copy()
    fut[:, 600:] *= -3.0
    sp2, _ = dec.stream(fut[0], fut[1])
    assert np.array_equal(sp2[:600], sp[:600]) and not np.allclose(sp2[600:], sp[600:])
    from odometry.decoder import StreamingSpeedDecoder

    assert isinstance(dec, StreamingSpeedDecoder)
    tcn = run_decoder(TCN(load_config("tiny").tcn), load_config("tiny"), None, run)
    assert isinstance(tcn, RunDecoder) and not isinstance(tcn, StreamingSpeedDecoder)


def test_graph_cost_is_the_closed_form(tmp_path):
    s = StreamingSettings(hidden=32, head_hidden=16, bank_taus_s=(0.01, 0.1))
    dec = StreamingDecoder(s)
    p = export_streaming(dec, tmp_path / "s.onnx")
    H, F_, K = 32, 2 + 4 * 2, 16
    gru = 3 * H * F_ + 3 * H * H
    head = (H + F_) * K + K * 2  # the standardised features skip the GRU into the head
    c = graph_cost(p)
    assert c.macs == gru + head and c.matrix_params == gru + head
    assert c.matrix_bytes == 4 * (gru + head)
    q = graph_cost(quantize_onnx(p, tmp_path / "q.onnx"))
    assert q.macs == c.macs and q.matrix_bytes == gru + head
    assert {o.domain: o.version for o in onnx.load(str(p)).opset_import}[""] == OPSET
    # the TCN's window: two dilated convs per block, a 1x1 where the width changes, the
    # attention's two 1x1 convs over T samples, and the head's linears
    ts = TCNSettings(channels=(4, 4, 8), groups=4, attention_hidden=6, head_hidden=10)
    T = 200
    pt = export_tcn(TCN(ts), tmp_path / "t.onnx", T)
    conv, cin = 0, 2
    for ch in ts.channels:
        conv += T * 3 * (cin * ch + ch * ch) + (T * cin * ch if cin != ch else 0)
        cin = ch
    conv += T * (8 * 6 + 6 * 1)
    lin = 8 * 10 + ts.head_layers * 10 * 10 + 10 * 2
    assert graph_cost(pt).macs_by_op == {"Conv": conv, "Gemm": lin}


def test_per_channel_quantisation_error_is_half_a_step():
    g = np.random.default_rng(1)
    w = g.standard_normal((6, 9)).astype(np.float32) * np.arange(1, 7)[:, None]
    w[2] = 0.0
    q, scale = R.quantize_per_channel(w, axis=0)
    assert q.dtype == np.int8 and np.abs(q).max() == 127
    assert np.allclose(scale[[0, 1, 3]], np.abs(w[[0, 1, 3]]).max(axis=1) / 127)
    err = np.abs(q * scale[:, None] - w)
    assert np.all(err <= scale[:, None] / 2 + 1e-7) and scale[2] == 1.0 and not q[2].any()


@pytest.mark.slow
def test_export_decoder_cli_refuses_bad_input_without_traceback(run, tmp_path, capsys):
    assert mvio(["export-decoder", "--run", str(tmp_path / "nope"), "--out", "d.onnx"]) == 2
    assert "run folder not found" in capsys.readouterr().err
    assert mvio(["export-decoder", "--run", str(run), "--out", str(tmp_path / "d.txt")]) == 2
    assert "must name a .onnx file" in capsys.readouterr().err
    assert not (tmp_path / "d.txt").exists()


@pytest.mark.slow
def test_stream_benchmark_records_only_held_out_trajectories(run):
    """benchmarks/decoder_stream.py's recordings come from the run's test split (the split
    of codesign.data.trajectory_split, not one of its own) at the requested length, with
    each one's true speed from its trajectory."""
    import importlib.util
    from pathlib import Path

    from codesign import data as D

    path = Path(__file__).parents[2] / "benchmarks" / "decoder_stream.py"
    spec = importlib.util.spec_from_file_location("decoder_stream_bench", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    x, speed, traj = bench.recordings(run, 1.5, 3)
    cfg = load_run(run).config
    trajs, _ = D.load_trajectories(cfg)
    test = D.trajectory_split(cfg, len(trajs))["test"]
    assert x.shape == (3, 2, 1500) and speed.shape == (3, 1500)
    assert set(traj.tolist()) <= set(test)
    for v, t in zip(speed, traj):  # each row is a contiguous slice of its trajectory's speed
        full = D.forward_speed(trajs[int(t)])
        starts = [s for s in range(len(full) - 1499) if np.array_equal(full[s : s + 1500], v)]
        assert starts
    assert np.abs(x).max() > 0


@pytest.mark.slow
def test_reports_name_a_streaming_run_as_such(run):
    """Table captions and mask reports say which decoder a run has (not "TCN" for all)."""
    from mvio.evaluation import masks_line, resolve_run
    from mvio.runs import trained_design

    assert load_run_decoder(run).label == "streaming decoder"
    assert masks_line(resolve_run(run)).startswith(f"Sensor: streaming decoder of `{run}`")
    assert trained_design(run).decoder_name.startswith(f"streaming decoder of {run} ")
    assert masks_line(resolve_run("analytic")).startswith("Sensor: analytical decoder;")
