"""make_pretrained_env, and the refusal of observations a model cannot read."""

from __future__ import annotations

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest

import sb3_satgraph
from sb3_satgraph.pretrained import available_models, load_pretrained
from sb3_satgraph.pretrained_env import pretrained_env_kwargs


@pytest.fixture(scope="module")
def sat():
    """The shipped ``sat`` model (three extra channels) and an observation of its env."""
    model = load_pretrained("sat")
    env = sb3_satgraph.make_pretrained_env("sat")
    obs, _ = env.reset(seed=0)
    return model, env, obs


@pytest.mark.parametrize("name", sorted(available_models()))
def test_every_shipped_model_names_an_env_it_reads(name):
    env_id, kwargs = pretrained_env_kwargs(name)
    meta = available_models()[name]
    assert env_id == meta["env_id"]
    assert kwargs["observation_channels"] == list(meta.get("observation_channels", []))
    env = sb3_satgraph.make_pretrained_env(name)
    obs, _ = env.reset(seed=0)
    width = 6 + len(kwargs["observation_channels"]) + int(bool(meta.get("team_column")))
    assert np.shape(obs["x"])[-1] == width


@pytest.mark.parametrize("name", ["sat", "gcn-sat", "hetero-sat-team"])
def test_predict_runs_on_the_pretrained_env(name):
    model = load_pretrained(name)
    env = sb3_satgraph.make_pretrained_env(name)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    graph_action = model.policy.predict_graph(obs)
    assert np.array_equal(np.asarray(action), np.asarray(graph_action))


def test_the_readme_call_with_overrides(sat):
    env = sb3_satgraph.make_pretrained_env("sat", num_targets=2, max_steps=20)
    assert env.unwrapped.config.max_steps == 20
    obs, _ = env.reset(seed=0)
    sat[0].predict(obs)


def test_a_zip_without_json_reads_the_policy_options(tmp_path):
    path = tmp_path / "model.zip"
    shutil.copy(sb3_satgraph.pretrained.model_path("search"), path)
    env_id, kwargs = pretrained_env_kwargs(path)
    assert env_id == "SATGraph-SAT-v0"  # nothing records the env id
    assert kwargs == {"observation_channels": ["belief_mass", "view_gain", "reach_gain"]}
    env = sb3_satgraph.make_pretrained_env(str(path), env_id="SATGraph-Search-v0")
    assert env.spec.id == "SATGraph-Search-v0"


def test_the_world_options_a_model_records_make_its_env(tmp_path):
    path = tmp_path / "model.zip"
    shutil.copy(sb3_satgraph.pretrained.model_path("search"), path)
    meta = {"env_id": "SATGraph-Search-v0", "env_kwargs": {"grid_size": 9, "num_targets": [1, 3]}}
    path.with_suffix(".json").write_text(json.dumps(meta))
    _, kwargs = pretrained_env_kwargs(path)
    assert kwargs["grid_size"] == 9 and kwargs["num_targets"] == (1, 3)
    env = sb3_satgraph.make_pretrained_env(str(path))
    assert env.unwrapped.config.grid_size == 9
    assert (
        sb3_satgraph.make_pretrained_env(str(path), grid_size=11).unwrapped.config.grid_size == 11
    )


def test_the_shipped_team_model_plays_the_team_aware_channels_it_was_trained_on():
    _, kwargs = pretrained_env_kwargs("hetero-sat-team")
    assert kwargs["team_aware_channels"] is True
    assert load_pretrained("hetero-sat-team").policy.features_extractor.team_aware_channels


@pytest.mark.parametrize("bad", ["no-such-model", "missing/model.zip"])
def test_unknown_names_are_refused(bad):
    with pytest.raises(ValueError, match="model"):
        sb3_satgraph.make_pretrained_env(bad)


def test_a_file_that_is_not_a_model_is_refused(tmp_path):
    path = tmp_path / "empty.zip"
    path.write_bytes(b"")
    with pytest.raises(ValueError, match="not a saved SB3 model"):
        sb3_satgraph.make_pretrained_env(path)


@pytest.mark.parametrize("how", ["predict", "predict_graph"])
def test_an_observation_of_another_layout_names_the_env_to_make(sat, how):
    model = sat[0]
    plain, _ = gym.make("SATGraph-SAT-v0").reset(seed=0)  # 6 columns, the model reads 9
    act = model.predict if how == "predict" else model.policy.predict_graph
    with pytest.raises(ValueError) as error:
        act(plain)
    text = str(error.value)
    assert "observation_channels=['belief_mass', 'view_gain', 'reach_gain']" in text
    assert "make_pretrained_env" in text and "6 node columns" in text


def _broken(obs, key, index, value):
    out = {k: np.array(v, copy=True) for k, v in obs.items()}
    out[key][index] = value
    return out


@pytest.mark.parametrize(
    ("key", "index", "value", "message"),
    [
        ("x", (3, 1), np.nan, "NaN"),
        ("x", (0, 0), np.inf, "NaN or infinite"),
        ("robot", 0, 9999, "robot holds 9999"),
        ("robot", 0, -1, "robot holds -1"),
        ("robot", 0, 225, "padded row"),
        ("neighbors", 2, 500, "neighbors holds"),
        ("neighbors", 1, -2, "neighbors holds -2"),
        ("neighbors", 0, np.nan, "NaN"),
        ("edge_index", (0, 0), 1e6, "edge_index holds"),
    ],
)
@pytest.mark.parametrize("how", ["predict", "predict_graph"])
def test_bad_values_are_refused(sat, key, index, value, message, how):
    model, _, obs = sat
    if key == "robot" and value == 225:
        assert obs["node_mask"][225] == 0  # the 15x15 map's last padded row
    act = model.predict if how == "predict" else model.policy.predict_graph
    with pytest.raises(ValueError, match=message):
        act(_broken(obs, key, index, value))


def test_a_batch_is_checked_per_sample(sat):
    model, _, obs = sat
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    assert model.policy.predict_graph(batch).shape == (2,)
    # Row 3 of the second sample: inside sample 0's numbering, still refused there.
    batch["neighbors"][1, 0] = 226 + 3
    with pytest.raises(ValueError, match="neighbors holds"):
        model.policy.predict_graph(batch)


def test_another_padding_is_refused_by_predict_with_a_way_out(sat):
    model, env, _ = sat
    small = sb3_satgraph.make_pretrained_env("sat", grid_size=11)
    obs, _ = small.reset(seed=0)
    with pytest.raises(ValueError, match="predict_graph"):
        model.predict(obs)
    assert model.policy.predict_graph(obs) in range(4)


def test_missing_keys_are_refused(sat):
    model, _, obs = sat
    with pytest.raises(ValueError, match="lacks the keys"):
        model.policy.predict_graph({k: v for k, v in obs.items() if k != "neighbors"})
