"""A tiny CTC training run: the loss falls, checkpoints save and resume, the result recognises end to end."""

import json

import numpy as np
import pytest
import torch

from navir_avsr.lang.grammar import SENTENCES
from navir_avsr.model.recognizer import Recognizer
from navir_avsr.training.augment import NoiseBank, augment_clip
from navir_avsr.training.trainer import TrainConfig, Trainer, ctc_batch_loss
from tests.avsr_helpers import TINY, tiny_corpus, tiny_train_config

_cfg = tiny_train_config


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    corpus = tiny_corpus(root / "cache")
    torch.manual_seed(0)
    trainer = Trainer(_cfg(root / "run", epochs=6, noise_train="clean"), corpus=corpus, progress=False)
    losses = list(trainer.steps())
    return root, corpus, trainer, losses


def test_loss_decreases_on_a_handful_of_clips(run):
    _, _, trainer, losses = run
    assert len(losses) == trainer.total_steps == 12
    assert all(np.isfinite(losses))
    assert np.mean(losses[-3:]) < 0.8 * np.mean(losses[:3])


def test_checkpoints_and_log_are_written(run):
    root, _, trainer, _ = run
    assert (root / "run" / "last.pt").is_file() and (root / "run" / "best.pt").is_file()
    rows = [json.loads(line) for line in (root / "run" / "log.jsonl").read_text().splitlines()]
    assert any("val_wer" in r for r in rows) and any("loss" in r for r in rows)
    assert not list((root / "run").glob(".*tmp*"))  # atomic writes leave no temporaries


def test_resume_continues_from_the_checkpoint(run, tmp_path):
    root, corpus, trainer, _ = run
    # Stop a run after its first epoch, then resume it to the end.
    cfg = _cfg(tmp_path / "r", epochs=2)
    t1 = Trainer(cfg, corpus=corpus, progress=False)
    it = t1.steps()
    for _ in range(t1.per_epoch):
        next(it)
    it.close()
    t2 = Trainer(cfg, corpus=corpus, progress=False, resume=True)
    assert t2.step == t1.per_epoch and t2.epoch == 1
    a = {k: v.clone() for k, v in t1.model.state_dict().items()}
    for k, v in t2.model.state_dict().items():
        assert torch.equal(a[k], v), k
    assert len(list(t2.steps())) == t2.total_steps - t1.per_epoch


def test_trained_model_loads_into_a_recognizer(run):
    root, corpus, trainer, _ = run
    rec = Recognizer.load(root / "run" / "last.pt")
    clip = corpus.load(corpus.items("unseen")[0])
    r = rec.recognize(clip.audio, clip.sample_rate, clip.frames)
    assert r.sentence in SENTENCES and r.command is not None and np.isfinite(r.score)
    assert rec(clip.audio, clip.frames) == r.sentence


def test_qat_fine_tunes_a_float_checkpoint(run, tmp_path):
    root, corpus, _, _ = run
    cfg = _cfg(tmp_path / "q", qat=True, init=str(root / "run" / "last.pt"), epochs=1)
    t = Trainer(cfg, corpus=corpus, progress=False)
    losses = list(t.steps())
    assert all(np.isfinite(losses))
    rec = Recognizer.load(tmp_path / "q" / "last.pt")
    assert rec.quantized and rec.info()["quant"] == "hybrid"
    with pytest.raises(ValueError, match="already quantized"):
        Trainer(_cfg(tmp_path / "q2", qat=True, init=str(tmp_path / "q" / "last.pt")), corpus=corpus, progress=False)


def test_init_encoders_copies_shared_encoders_only(run, tmp_path):
    root, corpus, trainer, _ = run
    src = trainer.model.state_dict()
    t = Trainer(_cfg(tmp_path / "v", modality="video", init_encoders=(str(root / "run" / "last.pt"),)),
                corpus=corpus, progress=False)
    got = t.model.state_dict()
    enc = [k for k in got if k.startswith(("image_encoder.", "video_encoder."))]
    assert enc and all(torch.equal(got[k], src[k]) for k in enc)
    assert not torch.equal(got["head.layers.0.fc.weight"][:, :1], src["head.layers.0.fc.weight"][:, :1])
    rows = [json.loads(line) for line in (tmp_path / "v" / "log.jsonl").read_text().splitlines()]
    assert rows[0]["parts"] == ["image_encoder", "video_encoder"]
    with pytest.raises(ValueError, match="QAT"):
        TrainConfig(qat=True, init="x.pt", init_encoders=("y.pt",))


def test_init_encoders_refuses_an_encoder_of_another_width(run, tmp_path):
    root, corpus, _, _ = run
    wider = dict(TINY, alpha_image=0.25)
    with pytest.raises(ValueError, match="image_encoder has other shapes"):
        Trainer(_cfg(tmp_path / "w", modality="video", init_encoders=(str(root / "run" / "last.pt"),),
                     model_kwargs=wider), corpus=corpus, progress=False)


def test_augmentation_mixes_noise_flips_and_jitters():
    cfg = TrainConfig(aug_ratio=1.0, flip_p=1.0, jitter_p=1.0)
    rng = np.random.default_rng(0)
    bank = NoiseBank("machinery", "train", count=2, seconds=1.0)
    audio = (0.1 * np.sin(np.arange(16000) / 5)).astype(np.float32)
    frames = np.arange(10 * 4 * 6, dtype=np.uint8).reshape(10, 4, 6)
    a, f, snr = augment_clip(audio, frames, cfg, rng, bank)
    assert snr in cfg.snrs_db and not np.allclose(a, audio)
    assert f.shape == frames.shape
    # every frame is a horizontally flipped neighbour (or itself at the clip edges)
    for t in range(10):
        assert any(np.array_equal(f[t], frames[min(max(s, 0), 9), :, ::-1]) for s in (t - 1, t + 1))
    clean = TrainConfig(noise_train="clean", flip_p=0.0, jitter_p=0.0)
    a2, f2, snr2 = augment_clip(audio, frames, clean, rng, bank)
    assert snr2 is None and np.array_equal(a2, audio) and np.array_equal(f2, frames)


def test_ctc_loss_is_low_for_the_right_alignment_and_high_for_a_wrong_one():
    V = 5
    counts = [6]
    good = torch.full((6, V), -10.0)
    for t, tok in enumerate([1, 0, 2, 0, 3, 0]):
        good[t, tok] = 10.0
    assert float(ctc_batch_loss(good, counts, [[1, 2, 3]])) < 0.01
    assert float(ctc_batch_loss(good, counts, [[4, 4, 4]])) > 5.0


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="modality"):
        TrainConfig(modality="lidar")
    with pytest.raises(ValueError, match="init"):
        TrainConfig(qat=True)


def test_ship_writes_a_half_precision_model_and_sums_wall_time(run, tmp_path):
    from navir_avsr.training.ship import ship_model, wall_time_s

    root, _, _, _ = run
    log = tmp_path / "log.jsonl"
    log.write_text("\n".join(json.dumps(r) for r in [
        {"time": 100.0, "event": "start"}, {"time": 130.0, "step": 1},  # killed after 30 s
        {"time": 500.0, "event": "start"}, {"time": 510.0, "step": 2}, {"time": 520.0, "event": "done"}]))
    assert wall_time_s(log) == pytest.approx(50.0)
    p = ship_model(root / "run" / "last.pt", "tiny", dest=tmp_path)
    assert p.stat().st_size < 0.6 * (root / "run" / "last.pt").stat().st_size  # fp16, no optimizer state
    assert Recognizer.load(p).modality == "av"


def test_a_quantized_model_ships_its_weights_exactly(run, tmp_path):
    """fp16 storage would move the roundings a QAT model's integers come from."""
    from navir_avsr.model.modelio import load_model_file
    from navir_avsr.training.ship import ship_model

    root, corpus, _, _ = run
    t = Trainer(_cfg(tmp_path / "q", qat=True, init=str(root / "run" / "last.pt"), epochs=1), corpus=corpus,
                progress=False)
    list(t.steps())
    p = ship_model(tmp_path / "q" / "last.pt", "tiny_qat", dest=tmp_path)
    shipped, ck = load_model_file(p)["state_dict"], load_model_file(tmp_path / "q" / "last.pt")["state_dict"]
    assert shipped.keys() == ck.keys()
    for k, v in ck.items():
        assert shipped[k].dtype == v.dtype and torch.equal(shipped[k], v), k
    assert Recognizer.load(p).quantized


def test_lip_appearance_warps_every_frame_alike():
    from navir_avsr.training.augment import lip_appearance

    frames = np.zeros((6, 44, 88), np.uint8)
    frames[:, 15:30, 20:70] = 200  # a bright "mouth" block
    a = lip_appearance(frames, np.random.default_rng(3))
    b = lip_appearance(frames, np.random.default_rng(3))
    assert a.dtype == np.uint8 and a.shape == frames.shape and np.array_equal(a, b)
    assert not np.array_equal(a, frames)
    # one warp per clip: the bright block's centroid sits at the same place in every frame
    cy = [(np.nonzero(f > 120)[0]).mean() for f in a]
    assert np.ptp(cy) < 0.5
    cfg = TrainConfig(geom_p=1.0, flip_p=0.0, jitter_p=0.0, noise_train="clean")
    _, f, _ = augment_clip(np.ones(100, np.float32), frames, cfg, np.random.default_rng(0), None)
    assert not np.array_equal(f, frames)


def test_mel_warp_moves_a_formant_up_and_keeps_identity_at_one():
    from navir_avsr.training.augment import warp_mel

    spec = np.full((112, 20), 40, np.uint8)
    spec[50] = 250  # one bright band
    assert np.allclose(warp_mel(spec, 1.0), spec)
    up, down = warp_mel(spec, 1.1).mean(axis=1), warp_mel(spec, 0.9).mean(axis=1)
    assert np.argmax(down) < 50 < np.argmax(up)


def test_spec_augment_changes_the_spectrogram_and_keeps_the_windows_aligned(tmp_path):
    from navir_avsr.model.features import extract, with_spec
    from navir_avsr.training.augment import spec_augment
    from tests.avsr_helpers import lips, speechlike

    f = extract(speechlike(1.5), 16000, lips(1.5))
    aug = spec_augment(f.spec, np.random.default_rng(1))
    assert aug.shape == f.spec.shape and aug.dtype == np.uint8 and not np.array_equal(aug, f.spec)
    g = with_spec(f, aug)
    assert g.spec_windows.shape == f.spec_windows.shape and np.array_equal(g.frame_index, f.frame_index)
    # the windows are cut from the new spectrogram at the old places
    same = with_spec(f, f.spec.copy())
    assert np.array_equal(same.spec_windows, f.spec_windows)
    with pytest.raises(ValueError, match="probability"):
        TrainConfig(spec_p=1.5)


def test_qat_learns_the_relu_ranges_only_when_asked(run, tmp_path):
    from navir_avsr.model.nn.quant import RANGE_FLOOR, qat_blocks

    root, corpus, _, _ = run
    init = str(root / "run" / "last.pt")
    fixed = Trainer(_cfg(tmp_path / "fixed", qat=True, init=init, epochs=1), corpus=corpus, progress=False)
    learned = Trainer(_cfg(tmp_path / "learned", qat=True, init=init, epochs=1, range_lr=0.05), corpus=corpus,
                      progress=False)
    start = {n: b.act_max.item() for n, b in qat_blocks(learned.model)}
    assert start == {n: float(b.act_max) for n, b in qat_blocks(fixed.model)}  # the same calibration
    list(fixed.steps()), list(learned.steps())
    kinds = {n: b.act for n, b in qat_blocks(learned.model)}
    moved = {n for n, b in qat_blocks(learned.model) if b.act_max.item() != start[n]}
    assert moved and all(kinds[n] == "relu" for n in moved)  # relu6 ranges stay at 6
    assert all(b.act_max.item() == start[n] for n, b in qat_blocks(fixed.model))
    assert all(b.act_max.item() >= RANGE_FLOOR for _, b in qat_blocks(learned.model))
    # The learned ranges are saved and the integer path follows them.
    rec = Recognizer.load(tmp_path / "learned" / "last.pt")
    assert {n: float(b.act_max) for n, b in qat_blocks(rec.model)} == pytest.approx(
        {n: b.act_max.item() for n, b in qat_blocks(learned.model)})
    assert not any(p.requires_grad for p in (b.act_max for _, b in qat_blocks(rec.model)))
    clip = corpus.load(corpus.items("unseen")[0])
    ref = rec.logits(clip.audio, clip.sample_rate, clip.frames)
    got = Recognizer.load(tmp_path / "learned" / "last.pt", backend="integer").logits(
        clip.audio, clip.sample_rate, clip.frames)
    assert (got.argmax(1) == ref.argmax(1)).mean() >= 0.95
    # 10 % of the range: the integer path holds the engine's steps (a 1/16 grid), which on this tiny
    # model's small steps flips more activations than float rounding does (tests/navir_avsr/test_nn_quant.py).
    assert np.abs(got - ref).max() <= 0.1 * (ref.max() - ref.min())
    # A resumed run keeps learning them (the optimizer has its second group back).
    again = Trainer(_cfg(tmp_path / "learned", qat=True, init=init, epochs=2, range_lr=0.05), corpus=corpus,
                    progress=False, resume=True)
    assert len(again.opt.param_groups) == 2 and again.opt.param_groups[1]["base_lr"] == 0.05
    with pytest.raises(ValueError, match="optimizer does not match"):
        Trainer(_cfg(tmp_path / "learned", qat=True, init=init, epochs=2), corpus=corpus, progress=False,
                resume=True)


def test_range_gradient_is_lsq():
    from navir_avsr.model.nn.layers import fake_quant_act

    z = torch.tensor([-1.0, 0.26, 0.74, 2.0])  # below, inside (two points), above a range of 1.5
    a = torch.tensor(1.5, requires_grad=True)
    fake_quant_act(z, a, 2).sum().backward()  # 3 levels above 0, step 0.5
    q = torch.tensor([0.52, 1.48])
    inside = float((q.round() - q).sum()) / 3
    assert float(a.grad) == pytest.approx(inside + 1.0)


def test_sparsity_penalty_lowers_the_firing_rate(run, tmp_path):
    """Same QAT start, same batches: the run with the activity penalty ends with fewer non-zero activations."""
    from navir_avsr.model.nn.quant import firing_rates

    root, corpus, _, _ = run
    init = str(root / "run" / "last.pt")
    rates = {}
    for lam in (0.0, 50.0):
        torch.manual_seed(0)
        t = Trainer(_cfg(tmp_path / f"s{lam:g}", qat=True, init=init, epochs=8, sparsity=lam), corpus=corpus,
                    progress=False)
        list(t.steps())
        batch = t._batch(t.train_items[:4], np.random.default_rng(0))[0]
        rates[lam] = firing_rates(t.model, [batch])["mean"]
    assert rates[50.0] < 0.75 * rates[0.0], rates
    rows = [json.loads(line) for line in (tmp_path / "s50" / "log.jsonl").read_text().splitlines()]
    logged = [r for r in rows if "firing_rate" in r]
    assert logged and all(0.0 <= r["firing_rate"] <= 1.0 for r in logged)
    control = (tmp_path / "s0" / "log.jsonl").read_text().splitlines()
    assert not any("firing_rate" in json.loads(line) for line in control)


def test_sparsity_needs_a_quantized_run(run, tmp_path):
    root, corpus, _, _ = run
    with pytest.raises(ValueError, match="quantized"):
        Trainer(_cfg(tmp_path / "f", sparsity=1.0), corpus=corpus, progress=False)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="sparsity"):
            TrainConfig(sparsity=bad)


def test_activity_meter_counts_every_quantized_activation():
    from navir_avsr.model.nn import NavirAVSR
    from navir_avsr.model.nn.quant import ActivityMeter, firing_rates, prepare_qat, qat_blocks

    torch.manual_seed(0)
    m = NavirAVSR(40, "audio")
    spec = torch.randint(0, 256, (3, 1, 112, 60)).float()
    with pytest.raises(ValueError, match="quantize"):
        ActivityMeter(m)
    prepare_qat(m, [{"spec": spec}])
    meter = ActivityMeter(m)
    with meter:
        m(spec=spec)
    assert meter.rate() == pytest.approx(firing_rates(m, [{"spec": spec}])["mean"])
    p = meter.penalty()
    assert p.requires_grad and float(p.detach()) == pytest.approx(meter.rate())  # the rate itself
    p.backward()
    w = m.spec_encoder.backbone.blocks.conv_0.conv.weight
    assert w.grad is not None and w.grad.abs().sum() > 0
    n_acts = sum(1 for _, b in qat_blocks(m) if b.act != "none")
    assert len(meter.blocks) == n_acts
    m(spec=spec)  # outside the context: nothing more is counted
    assert meter.rate() == pytest.approx(firing_rates(m, [{"spec": spec}])["mean"])
    meter.reset()
    assert float(meter.penalty()) == 0.0 and meter.rate() == 0.0


def test_threshold_lr_learns_the_activation_biases_in_their_own_group(run, tmp_path):
    from navir_avsr.model.nn.quant import qat_blocks, threshold_parameters

    root, corpus, _, _ = run
    init = str(root / "run" / "last.pt")
    t = Trainer(_cfg(tmp_path / "t", qat=True, init=init, epochs=1, threshold_lr=0.01), corpus=corpus,
                progress=False)
    groups = {g["name"]: g for g in t.opt.param_groups}
    assert set(groups) == {"weights", "thresholds"} and groups["thresholds"]["base_lr"] == 0.01
    ids = {id(p) for p in groups["thresholds"]["params"]}
    assert ids == {id(p) for p in threshold_parameters(t.model)}
    assert not ids & {id(p) for p in groups["weights"]["params"]}
    logits_bias = dict(qat_blocks(t.model))["head.layers.1"].fc.bias
    assert id(logits_bias) not in ids  # no activation, no threshold
    before = [p.detach().clone() for p in groups["thresholds"]["params"]]
    list(t.steps())
    assert any(not torch.equal(a, p) for a, p in zip(before, groups["thresholds"]["params"]))
    again = Trainer(_cfg(tmp_path / "t", qat=True, init=init, epochs=2, threshold_lr=0.01), corpus=corpus,
                    progress=False, resume=True)
    assert [g["name"] for g in again.opt.param_groups] == ["weights", "thresholds"]
    assert again.opt.param_groups[1]["base_lr"] == 0.01
    with pytest.raises(ValueError, match="quantized"):
        Trainer(_cfg(tmp_path / "f", threshold_lr=0.01), corpus=corpus, progress=False)
    with pytest.raises(ValueError, match="threshold_lr"):
        TrainConfig(threshold_lr=-1.0)


def test_the_sparsity_weight_ramps_up():
    from navir_avsr.training.trainer import sparsity_weight

    cfg = TrainConfig(sparsity=4.0, sparsity_ramp=100)
    assert [sparsity_weight(s, cfg) for s in (0, 25, 100, 400)] == [0.0, 1.0, 4.0, 4.0]
    assert sparsity_weight(0, TrainConfig(sparsity=4.0)) == 4.0  # no ramp: full weight at once
    with pytest.raises(ValueError, match="sparsity_ramp"):
        TrainConfig(sparsity_ramp=-1)


def test_distillation_adds_the_teachers_posteriors(run, tmp_path):
    """A student distilled from a teacher: the term is 0 against itself, and a wrong teacher is refused."""
    from navir_avsr.training.trainer import distill_loss

    root, corpus, _, _ = run
    z = torch.randn(5, 7)
    assert float(distill_loss(z, z, 2.0)) == pytest.approx(0.0, abs=1e-6)
    assert float(distill_loss(z, torch.randn(5, 7), 2.0)) > 0
    teacher = str(root / "run" / "last.pt")
    torch.manual_seed(0)
    t = Trainer(_cfg(tmp_path / "d", epochs=1, distill_from=teacher, distill_weight=1.0), corpus=corpus,
                progress=False)
    assert t.teacher is not None and not any(p.requires_grad for p in t.teacher.parameters())
    assert all(np.isfinite(list(t.steps())))
    events = [json.loads(line) for line in (tmp_path / "d" / "log.jsonl").read_text().splitlines()]
    assert any(e.get("event") == "teacher" for e in events)
    with pytest.raises(ValueError, match="other features"):
        Trainer(_cfg(tmp_path / "e", epochs=1, distill_from=teacher, distill_weight=1.0, spec_norm="sliding",
                     frame_norm="sliding"), corpus=corpus, progress=False)
    with pytest.raises(ValueError, match="both distill_from"):
        TrainConfig(distill_weight=1.0)
