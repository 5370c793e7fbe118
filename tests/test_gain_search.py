"""benchmarks/gain_search.py: the untrained law is boids, each law moves only its own
parameters, the ES step climbs, and a tiny search writes its paired held-out scores."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from flockzoo.baselines import make_policy
from flockzoo.baselines.boids import boids
from flockzoo.baselines.perception import Sensing
from flockzoo.config import FlockConfig
from flockzoo.task import ObservationLayout
from tests.helpers import load_benchmark

pytest.importorskip("tensordict", reason="the train extra")


@pytest.fixture
def gs(monkeypatch):
    return load_benchmark("gain_search", monkeypatch)


def observations(config: FlockConfig, rows: int = 64) -> torch.Tensor:
    size = ObservationLayout.from_config(config).size
    obs = torch.rand(rows, size, generator=torch.Generator().manual_seed(3))
    layout = ObservationLayout.from_config(config)
    angle = torch.rand(rows) * 6.28
    obs[:, layout.heading_error_cos] = angle.cos().unsqueeze(-1)
    obs[:, layout.heading_error_sin] = angle.sin().unsqueeze(-1)
    return obs


def test_the_untrained_law_is_boids_at_its_defaults(gs):
    config = FlockConfig()
    net = gs.make_net(config)
    theta = torch.nn.utils.parameters_to_vector(net.mlp.parameters()).detach().numpy()
    assert not theta.any()  # the output layer starts at zero
    obs = observations(config)
    law = gs.GainLaw(theta, config)
    expected = boids(obs, Sensing.from_config(config))
    assert torch.allclose(law(obs), expected, atol=1e-6)
    assert np.allclose(law(obs.numpy()), expected.numpy(), atol=1e-6)  # numpy in, numpy out


def test_the_constant_law_moves_only_the_five_biases_and_the_linear_law_everything(gs):
    net = gs.make_net(FlockConfig())
    size = sum(p.numel() for p in net.mlp.parameters())
    assert gs.free_mask(net, "constant").sum() == 5
    assert gs.free_mask(net, "linear").sum() == size
    with pytest.raises(ValueError, match="unknown law"):
        gs.free_mask(net, "quadratic")


def test_a_constant_law_acts_alike_on_every_observation_and_scales_the_gains(gs):
    config = FlockConfig()
    net = gs.make_net(config)
    theta = np.zeros(sum(p.numel() for p in net.mlp.parameters()))
    theta[-5:] = 10.0  # tanh saturates: every gain at twice its default
    law = gs.GainLaw(theta, config)
    gains = law.net.gains(observations(config))
    assert torch.allclose(gains, 2.0 * law.net.base_gains.expand_as(gains), rtol=1e-5)


def test_the_constant_law_is_boids_at_its_boids_params_and_a_linear_law_has_none(gs):
    config = FlockConfig()
    net = gs.make_net(config)
    theta = np.zeros(sum(p.numel() for p in net.mlp.parameters()))
    theta[-5:] = np.random.default_rng(1).uniform(-2.0, 2.0, 5)
    params = gs.boids_params(theta, config)
    assert set(params) == set(gs.GAINS)
    obs = observations(config)
    scripted = make_policy("boids", config, **params)
    assert torch.allclose(torch.as_tensor(scripted(obs)), gs.GainLaw(theta, config)(obs), atol=1e-6)
    theta[0] = 0.1  # one weight on the observation: the gains are no longer constants
    with pytest.raises(ValueError, match="not a constant law"):
        gs.boids_params(theta, config)


def test_the_es_step_points_up_the_fitness(gs):
    rng = np.random.default_rng(0)
    eps = rng.standard_normal((16, 3))
    target = np.array([1.0, -2.0, 0.5])
    plus, minus = eps @ target, -(eps @ target)  # fitness linear along target
    grad = gs.es_step(np.zeros(3), eps, plus, minus, sigma=0.1)
    cosine = grad @ target / (np.linalg.norm(grad) * np.linalg.norm(target))
    assert cosine > 0.8
    adam = gs.Adam(3, lr=0.05)
    assert np.allclose(np.abs(adam.step(grad)), 0.05)  # Adam's first step: lr per coordinate


@pytest.mark.slow
def test_a_tiny_search_records_its_generations_and_paired_held_out_scores(gs, tmp_path):
    out = tmp_path / "search.json"
    args = ["--law", "linear", "--task", "bends", "--score-on", "open", "--generations", "1",
            "--pairs", "1", "--episodes", "1", "--maps", "1", "--out", str(out)]  # fmt: skip
    assert gs.main(args) == 0
    data = json.loads(out.read_text())
    (gen,) = data["generations"]
    assert gen["law_minus_boids"] == 0.0  # the untrained law is boids, on the same episodes
    row = data["held_out"]["open"]
    assert row["boids"]["episodes"] == 16 and row["law"]["episodes"] == 16
    d = row["law_minus_boids"]
    assert d["low"] <= d["mean"] <= d["high"]
    assert len(data["theta"]) == 5 * (ObservationLayout.from_config(FlockConfig()).size + 1)


def test_an_init_of_another_law_size_is_refused_by_name(gs, tmp_path):
    bad = tmp_path / "other.json"
    bad.write_text(json.dumps({"theta": [0.0, 1.0]}))
    args = ["--law", "linear", "--init", str(bad), "--generations", "1", "--out",
            str(tmp_path / "out.json")]  # fmt: skip
    with pytest.raises(SystemExit, match="2 parameters, the law has"):
        gs.main(args)
    assert not (tmp_path / "out.json").exists()


@pytest.mark.slow
def test_compare_pairs_two_searches_laws_on_the_held_out_episodes(gs, tmp_path):
    net = gs.make_net(FlockConfig())
    size = sum(p.numel() for p in net.mlp.parameters())
    boids_law = tmp_path / "boids.json"
    boids_law.write_text(json.dumps({"theta": [0.0] * size}))
    out = tmp_path / "compare.json"
    args = ["--compare", str(boids_law), str(boids_law), "--score-on", "open", "--out", str(out)]
    assert gs.main(args) == 0
    data = json.loads(out.read_text())
    assert data["command"] == "python benchmarks/gain_search.py " + " ".join(args)
    row = data["held_out"]["open"]
    assert row["law_minus_reference"] == {"mean": 0.0, "low": 0.0, "high": 0.0}  # the same law
    assert row["scores"]["law"] == row["scores"]["reference"] and len(row["scores"]["law"]) == 16
