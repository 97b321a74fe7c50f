"""The one model loader and the one reader/writer of a shipped model's ``.json``."""

from __future__ import annotations

import json

import pytest
import torch
from sb3_contrib import MaskablePPO

from sb3_satgraph.envs import SATGraphEnv
from sb3_satgraph.evaluation.agents import make_agent
from sb3_satgraph.policies import MaskableSATGraphPolicy
from sb3_satgraph.pretrained import (
    MODELS_DIR,
    available_models,
    load_model,
    load_pretrained,
    read_metadata,
    write_metadata,
)

SHIPPED = sorted(available_models())


def _same_parameters(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


@pytest.mark.parametrize("name", SHIPPED)
def test_make_agent_and_load_pretrained_load_the_same_model(name):
    path = MODELS_DIR / f"{name}.zip"
    agent = make_agent(str(path))
    model = load_pretrained(name)
    assert type(agent.model) is type(model)
    assert _same_parameters(agent.model.policy, model.policy)


def test_maskable_zip_without_json_loads_as_maskable(tmp_path):
    env = SATGraphEnv(grid_size=7, num_targets=2, max_steps=20)
    model = MaskablePPO(
        MaskableSATGraphPolicy,
        env,
        n_steps=16,
        batch_size=16,
        n_epochs=1,
        seed=0,
        policy_kwargs=dict(hidden_dim=8),
        device="cpu",
    )
    path = tmp_path / "tiny.zip"
    model.save(path)
    assert not path.with_suffix(".json").exists()
    loaded = load_model(path)
    assert isinstance(loaded, MaskablePPO)
    assert _same_parameters(loaded.policy, model.policy)
    # make_agent takes the same road.
    assert isinstance(make_agent(str(path)).model, MaskablePPO)


def test_metadata_round_trip(tmp_path):
    meta = {"name": "x", "algo": "ppo", "overrides": ["a:1"], "wall_clock_s": 1.5}
    written = write_metadata(tmp_path / "x.zip", meta)
    assert written == tmp_path / "x.json"
    assert written.read_text() == json.dumps(meta, indent=2) + "\n"
    assert read_metadata(tmp_path / "x.zip") == meta
    assert read_metadata(written) == meta
    assert not list(tmp_path.glob(".*.tmp"))  # the atomic write leaves nothing behind


def test_read_metadata_of_a_shipped_name():
    assert read_metadata("sat") == read_metadata(MODELS_DIR / "hetero-sat.zip")
    with pytest.raises(ValueError, match="no pretrained model"):
        read_metadata("no-such-model")
