"""The unfamiliar-motion gate: its scores, its fit, the checkpoint table and what it does to the FSM."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from services.operator_side.synthetic import DEMO_SCRIPT, Segment, synthesize
from services.recognizer.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from services.recognizer.fsm import ActionFSM, FSMConfig
from services.recognizer.gate import FamiliarityGate, auroc, familiarity, fpr_at_tpr, threshold_at_tpr
from services.recognizer.service import RecognitionPipeline
from services.recognizer.settings import RecognizerSettings
from services.recognizer.streaming import StreamingRecognizer
from shared.schemas import Observation


def test_energy_is_the_log_sum_exp_of_the_logits_and_msp_the_top_probability() -> None:
    z = np.array([[2.0, 0.0, -1.0], [10.0, 10.0, 10.0]])
    np.testing.assert_allclose(familiarity(z, "energy"), np.log(np.exp(z).sum(1)))
    np.testing.assert_allclose(familiarity(z, "msp"), [np.exp(2) / np.exp(z[0]).sum(), 1 / 3])
    # large logits everywhere (a familiar window) score higher than small ones, whatever the argmax
    assert familiarity(np.array([8.0, 1.0]), "energy") > familiarity(np.array([1.0, 0.0]), "energy")
    with pytest.raises(ValueError, match="unknown score 'entropy'"):
        familiarity(z, "entropy")


def test_threshold_auroc_and_fpr() -> None:
    rng = np.random.default_rng(0)
    inl = rng.normal(5.0, 1.0, 2000)
    t = threshold_at_tpr(inl, 0.95)
    assert (inl >= t).mean() == pytest.approx(0.95, abs=0.01)
    assert auroc(inl, inl - 100) == 1.0 and auroc(inl - 100, inl) == 0.0
    assert auroc(np.ones(10), np.ones(10)) == 0.5  # ties count half
    assert fpr_at_tpr(inl, rng.normal(0.0, 1.0, 2000)) < 0.01
    with pytest.raises(ValueError, match="no windows"):
        threshold_at_tpr(np.zeros(0), 0.95)


def test_an_unfamiliar_window_never_starts_or_switches_but_still_confirms() -> None:
    fsm = ActionFSM(FSMConfig(k=3, confidence_floor=0.5))
    for t in range(10):  # confident cut, but unfamiliar: unsure, the robot does nothing
        d = fsm.step("cut", 0.99, t * 0.05, familiar=False)
    assert d.desired == "hold" and fsm.current is None
    for t in range(10, 13):
        d = fsm.step("cut", 0.99, t * 0.05)
    assert fsm.current == "cut"
    for t in range(13, 30):  # a switch to stab needs familiar windows too
        d = fsm.step("stab", 0.99, t * 0.05, familiar=False)
        assert fsm.current == "cut"
    d = fsm.step("cut", 0.99, 1.6, familiar=False)  # confirming the running action is allowed
    assert d.desired == "cut"


def test_the_gate_table_is_validated_and_optional(tmp_path: Path) -> None:
    ck = load_checkpoint()
    ck.gate = {}
    save_checkpoint(tmp_path / "none.pt", ck)
    assert StreamingRecognizer.from_checkpoint(tmp_path / "none.pt").gate is None
    ck.gate = {"threshold": float("nan")}
    save_checkpoint(tmp_path / "bad.pt", ck)
    with pytest.raises(CheckpointError, match="key 'gate' does not fit the familiarity gate"):
        load_checkpoint(tmp_path / "bad.pt")
    ck.gate = FamiliarityGate(threshold=3.0, score_name="energy").to_dict()
    save_checkpoint(tmp_path / "ok.pt", ck)
    assert load_checkpoint(tmp_path / "ok.pt").gate["threshold"] == 3.0


def _gated(tmp_path: Path, threshold: float) -> Path:
    ck = load_checkpoint()
    ck.gate = FamiliarityGate(threshold=threshold, score_name="energy").to_dict()
    return save_checkpoint(tmp_path / f"gate_{threshold}.pt", ck)


def _run(settings: RecognizerSettings, nodes: np.ndarray) -> tuple[list[str], RecognitionPipeline, int]:
    pipe = RecognitionPipeline(settings, session="t")
    starts: list[str] = []
    unsure = 0
    for t in range(len(nodes)):
        obs = Observation(session="t", seq=t, frame_time=t / 20, nodes=nodes[t], source="synthetic")
        rec = pipe.push(obs, now=t / 20)
        unsure += rec.unsure
        if pipe.fsm.current is not None and (not starts or starts[-1] != pipe.fsm.current):
            starts.append(pipe.fsm.current)
    return starts, pipe, unsure


def test_a_gate_nothing_passes_keeps_the_robot_still_and_counts_unsure(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    nodes = synthesize([Segment(None, 2.0), Segment("stab", 5.0)], seed=3).nodes
    starts, pipe, unsure = _run(RecognizerSettings(checkpoint=_gated(tmp_path, 1e9), gate=True), nodes)
    assert starts == [] and unsure > 0 and pipe.unsure_windows == unsure
    # the same stream with the gate switched off (the default) acts
    starts, _, unsure = _run(RecognizerSettings(checkpoint=_gated(tmp_path, 1e9), gate=False), nodes)
    assert starts == ["stab"] and unsure == 0
    # and a gate everything passes changes nothing
    starts, _, unsure = _run(RecognizerSettings(checkpoint=_gated(tmp_path, -1e9), gate=True), nodes)
    assert starts == ["stab"] and unsure == 0


def test_streaming_scores_each_window_with_the_checkpoints_gate(tmp_path: Path) -> None:
    rec = StreamingRecognizer.from_checkpoint(_gated(tmp_path, 0.0))
    nodes = synthesize(DEMO_SCRIPT[:2], seed=1).nodes
    outs = [rec.push(n) for n in nodes]
    ready = [o for o in outs if o.probabilities is not None]
    assert ready and all(o.familiarity is not None and o.familiar == (o.familiarity >= 0.0) for o in ready)
    assert all(o.familiarity is None for o in outs if not o.ready)


def test_fit_gate_passes_the_asked_share_and_the_report_counts_minus_one_windows(tmp_path: Path) -> None:
    from services.operator_side.synthetic import generate_dataset
    from services.recognizer.training.dataset import load_sessions
    from services.recognizer.training.gate_fit import fit_gate, gate_report

    torch.set_num_threads(1)
    generate_dataset(tmp_path, sessions=8, frames=80, non_action_sessions=2, seed=5, progress=False)
    sessions = load_sessions(tmp_path)
    ck = load_checkpoint()
    gate = fit_gate(ck, sessions, tpr=0.9, stride=2)
    assert gate.fitted_windows >= 20 and gate.tpr == 0.9
    ck.gate = gate.to_dict()
    rep = gate_report(ck, sessions, stride=2)
    assert 0.85 <= rep["action_windows_passing"] <= 0.95
    assert 0.0 <= rep["counted_as_action"] <= rep["classified_as_action"] <= 1.0
    assert set(rep["energy"]) == {"auroc", "fpr_at_95_tpr"} and rep["windows"]["non_action"] > 0
    with pytest.raises(ValueError, match="correctly recognised action windows"):
        fit_gate(ck, [s for s in sessions if s.kind == "non_action"])


def test_a_larger_ridge_shrinks_the_gate_s_precision(tmp_path: Path) -> None:
    """`teleop gate --ridge` (and teleop adapt's 0.1): the covariance is pulled toward its mean
    variance, so the precision's largest eigenvalue falls and more unseen windows pass."""
    from services.operator_side.synthetic import generate_dataset
    from services.recognizer.training.dataset import load_sessions
    from services.recognizer.training.gate_fit import fit_gate
    from services.recognizer.training.settings import GateSettings

    torch.set_num_threads(1)
    generate_dataset(tmp_path, sessions=8, frames=80, seed=5, progress=False)
    sessions = load_sessions(tmp_path)
    ck = load_checkpoint()
    tight, loose = (fit_gate(ck, sessions, tpr=0.9, stride=2, ridge=r) for r in (1e-3, 1.0))
    top = [np.linalg.eigvalsh(np.asarray(g.precision)).max() for g in (tight, loose)]
    assert top[1] < 0.5 * top[0]
    with pytest.raises(ValueError, match="ridge"):
        GateSettings(data=tmp_path, ridge=0)


def test_the_streaming_mahalanobis_score_is_the_offline_one(tmp_path: Path) -> None:
    """The live recognizer pools the features in its head ring; the lab pools them in a batch."""
    from services.recognizer.model import pooled_windows
    from services.recognizer.preprocess import preprocess_windows
    from services.recognizer.training.dataset import load_sessions
    from services.recognizer.training.gate_fit import fit_gate

    torch.set_num_threads(1)
    from services.operator_side.synthetic import generate_dataset

    generate_dataset(tmp_path / "d", sessions=8, frames=80, seed=6, progress=False)
    ck = load_checkpoint()
    gate = fit_gate(ck, load_sessions(tmp_path / "d"), stride=2)
    assert gate.score_name == "mahalanobis" and len(gate.means) == 4 and len(gate.precision) == 128
    ck.gate = gate.to_dict()
    path = save_checkpoint(tmp_path / "m.pt", ck)
    rec = StreamingRecognizer.from_checkpoint(path)
    nodes = synthesize([Segment("push", 4.0)], seed=2).nodes
    outs = [rec.push(n) for n in nodes]
    for t in (39, 60, 79):  # windows ending at frame t
        x = torch.from_numpy(preprocess_windows(nodes[t - 39 : t + 1][None], ck.preprocess).x)
        offline = gate.score(None, pooled_windows(ck.model, x)[0].detach().numpy())
        assert outs[t].familiarity == pytest.approx(offline, rel=1e-4, abs=1e-3)
        np.testing.assert_allclose(  # and the head ring still gives the same probabilities
            outs[t].probabilities,
            torch.softmax(ck.model.head(pooled_windows(ck.model, x)), -1)[0].detach().numpy(),
            atol=1e-5,
        )
