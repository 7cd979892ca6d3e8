"""Phase predictor: causal TCN over frozen-encoder features; at run time the phase only advances."""

import numpy as np
import pytest
import torch

from lapdrake.cli import main
from lapdrake.learning.config import PhaseConfig, config_to_yaml
from lapdrake.learning.phase_tcn import (CausalTcn, PhasePredictor, PhaseTracker, load_phase_predictor,
                                         train_phase)
from lapdrake.learning.synthetic import tiny_config, write_corpus
from lapdrake.learning.train import train_policy

torch.set_num_threads(1)


def tiny_phase_config(**kwargs):
    kwargs = {"steps": 30, **kwargs}
    return PhaseConfig(encoder=tiny_config().encoder, image_height=48, image_width=80, window=8,
                       channels=16, batch_size=16, **kwargs)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("phase_corpus")
    write_corpus(root, num_episodes=3, num_frames=40, height=48, width=80)
    return root


def test_tcn_is_causal_and_covers_its_window():
    torch.manual_seed(0)
    tcn = CausalTcn(in_dim=5, channels=8, kernel_size=2, window=16)
    assert tcn.receptive_field >= 16
    x = torch.randn(1, 20, 5)
    logits, timing = tcn(x)
    assert logits.shape == (1, 20, 4) and timing.shape == (1, 20, 2)
    y = x.clone()
    y[:, 12:] = torch.randn(1, 8, 5)  # change only the future of step 11
    logits_y, timing_y = tcn(y)
    torch.testing.assert_close(logits_y[:, :12], logits[:, :12])
    torch.testing.assert_close(timing_y[:, :12], timing[:, :12])
    assert not torch.allclose(logits_y[:, 12:], logits[:, 12:])


class ScriptedPredictor(PhasePredictor):
    """Emits the phase logits of a script, one entry per TCN call."""

    def __init__(self, script):
        super().__init__(tiny_phase_config())
        self.script = list(script)

    def forward(self, features):
        phase = self.script.pop(0)
        logits = torch.full((1, features.shape[1], 4), -10.0)
        logits[..., phase] = 10.0
        return logits, torch.full((1, features.shape[1], 2), 0.5)


def test_tracker_phase_only_advances():
    tracker = PhaseTracker(ScriptedPredictor([0, 1, 3, 0, 2, 3, 1]))
    frame = np.zeros((192, 320, 3), np.uint8)
    phases = [tracker.update(frame, 0.1 * k).phase for k in range(6)]
    assert phases == [0, 1, 3, 3, 3, 3]
    tracker.reset()  # a new episode starts from the first phase again
    assert tracker.update(frame, 10.0).phase == 1


def test_tracker_subsamples_to_the_tcn_frame_rate():
    tracker = PhaseTracker(ScriptedPredictor([1, 2]))
    frame = np.zeros((192, 320, 3), np.uint8)
    first = tracker.update(frame, 0.0)
    assert tracker.update(frame, 0.05) is first  # within one frame_dt: no new TCN step
    assert tracker.update(frame, 0.1).phase == 2


def test_train_phase_writes_a_standalone_checkpoint(corpus, tmp_path):
    result = train_phase(corpus, tiny_phase_config(), tmp_path / "phase.pt", progress=False, log=lambda *_: None)
    assert result.step == 30 and 0.0 <= result.val_accuracy <= 1.0
    predictor = load_phase_predictor(tmp_path / "phase.pt")
    assert not any(p.requires_grad for p in predictor.encoder.parameters())
    estimate = PhaseTracker(predictor).update(np.zeros((192, 320, 3), np.uint8), 0.0)
    assert 0 <= estimate.phase <= 3 and 0.0 <= estimate.phase_fraction <= 1.0


def test_cli_train_phase_with_a_policy_encoder(corpus, tmp_path):
    ckpt = tmp_path / "policy.pt"
    train_policy(corpus, tiny_config(), ckpt, steps=1, progress=False, log=lambda *_: None)
    config_path = tmp_path / "phase.yaml"
    config_path.write_text(config_to_yaml(tiny_phase_config()))
    out = tmp_path / "phase.pt"
    assert main(["train-phase", "--data", str(corpus), "--out", str(out), "--config", str(config_path),
                 "--encoder-ckpt", str(ckpt), "--steps", "5", "--no-progress"]) == 0
    predictor = load_phase_predictor(out)
    from lapdrake.learning.policy import load_policy

    policy_encoder = load_policy(ckpt).encoder.backbone.state_dict()
    for key, value in predictor.encoder.backbone.state_dict().items():
        assert torch.equal(value, policy_encoder[key]), key


def test_phase_predictor_system_feeds_each_new_frame_once_and_only_advances():
    from pydrake.systems.analysis import Simulator

    from lapdrake.contract import TimestampedImage
    from lapdrake.systems.control.phase_predictor import PhasePredictorSystem

    predictor = ScriptedPredictor([1, 3, 0])
    system = PhasePredictorSystem(predictor)
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    port = system.GetInputPort("endoscope_image")
    frame = np.zeros((192, 320, 3), np.uint8)
    port.FixValue(context, TimestampedImage(-np.inf, frame, -1))
    simulator.Initialize()
    out = system.GetOutputPort("predicted_phase")
    assert np.all(np.isnan(out.Eval(context)))  # no frame yet: PhaseSource holds
    seen = []
    for k in range(3):
        port.FixValue(context, TimestampedImage(0.1 * k, frame, k))
        simulator.AdvanceTo(0.1 * k + 0.15)  # one update per frame, and one more on the same frame
        seen.append(out.Eval(context)[0])
    assert seen == [1, 3, 3] and predictor.script == []  # three frames, three TCN calls, never back


def test_closed_loop_with_the_tcn_phase(corpus, tmp_path):
    from pydrake.systems.analysis import Simulator

    from lapdrake.builder import build_diagram
    from lapdrake.scenario import ScenarioError, load_scenario

    ckpt, phase_ckpt = tmp_path / "policy.pt", tmp_path / "phase.pt"
    train_policy(corpus, tiny_config(), ckpt, steps=1, progress=False, log=lambda *_: None)
    train_phase(corpus, tiny_phase_config(steps=2), phase_ckpt, progress=False, log=lambda *_: None)
    scenario = load_scenario()
    scenario.control.driver, scenario.control.policy_checkpoint = "policy", str(ckpt)
    scenario.control.phase_source = "tcn"
    with pytest.raises(ScenarioError, match="phase_checkpoint"):
        build_diagram(scenario, seed=0)
    scenario.control.phase_checkpoint = str(phase_ckpt)
    built = build_diagram(scenario, seed=0)
    simulator = Simulator(built.diagram)
    simulator.AdvanceTo(0.6)
    source = built.systems["phase_source"]
    phase = source.GetOutputPort("phase").Eval(source.GetMyContextFromRoot(simulator.get_context()))
    predicted = built.systems["phase_predictor"].GetOutputPort("predicted_phase").Eval(
        built.systems["phase_predictor"].GetMyContextFromRoot(simulator.get_context()))
    assert np.all(np.isfinite(predicted)) and phase[0] == predicted[0] and 0 <= phase[0] <= 3


def test_the_predictor_system_keeps_its_window_in_the_context():
    # Two Contexts of one system: advancing one does not move the other (a Context clone or a new
    # episode starts with an empty window and the initial phase).
    from pydrake.common.value import AbstractValue
    from pydrake.systems.analysis import Simulator

    from lapdrake.contract import TimestampedImage
    from lapdrake.systems.control.phase_predictor import PhasePredictorSystem

    system = PhasePredictorSystem(ScriptedPredictor([2] * 50))
    frame_dt = system._tracker.predictor.config.frame_dt_s

    def run(until):
        simulator = Simulator(system)
        context = simulator.get_mutable_context()
        for k in range(int(until / frame_dt) + 1):
            system.get_input_port().FixValue(context, AbstractValue.Make(TimestampedImage(
                capture_time_s=k * frame_dt, rgb=np.zeros((48, 80, 3), np.uint8), frame_index=k)))
            simulator.AdvanceTo(k * frame_dt + 1e-6)
        return simulator.get_context()

    first = run(5 * frame_dt)
    fresh = system.CreateDefaultContext()
    assert len(first.get_abstract_state(0).get_value().features) > 1
    assert fresh.get_abstract_state(0).get_value().features == ()
    assert system.GetOutputPort("predicted_phase").Eval(first)[0] == 2


def test_train_phase_reports_a_bad_episode_and_trains_on_the_rest(corpus, tmp_path):
    import shutil
    data = tmp_path / "pairs"
    shutil.copytree(corpus, data)
    victim = sorted(data.rglob("*.npz"))[0]
    victim.write_bytes(b"not an npz")  # a truncated or foreign file among the pairs
    lines = []
    result = train_phase(data, tiny_phase_config(steps=5), tmp_path / "phase.pt", progress=False, log=lines.append)
    assert result.step == 5
    assert any(line.startswith(f"skipped {victim}") for line in lines), lines
    report = torch.load(tmp_path / "phase.pt", weights_only=True)["data_report"]
    assert [p for p, _ in report["skipped"]] == [str(victim)]


def test_train_phase_on_nothing_readable_is_one_error(tmp_path):
    (tmp_path / "ep.npz").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="no training episode can be read"):
        train_phase(tmp_path, tiny_phase_config(steps=2), tmp_path / "phase.pt", progress=False, log=lambda *_: None)
