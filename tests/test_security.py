"""Issue 24 item 2: loading a model, a shipped name or a YAML file runs no code of the file.

Every crafted file here carries a pickled ``os.system`` call that would write a marker
file; the marker must never appear.
"""

from __future__ import annotations

import base64
import json
import os
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from sb3_satgraph.cli import evaluate, train
from sb3_satgraph.pretrained import MODELS_DIR, load_model, load_pretrained, model_path
from sb3_satgraph.safe_load import (
    load_for_training,
    load_yaml,
    pickled_global,
    read_model_zip,
)

SHIPPED = MODELS_DIR / "hetero-sat.zip"


class _RunsCode:
    """Pickles as ``os.system(command)``: what a crafted model file would hold."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


def _payload(marker: Path) -> dict:
    blob = base64.b64encode(pickle.dumps(_RunsCode(f"touch {marker}"))).decode()
    return {":type:": "<class 'abc.ABCMeta'>", ":serialized:": blob}


def _crafted(tmp_path: Path, *keys: str) -> tuple[Path, Path]:
    """A copy of a shipped model whose ``data`` entries ``keys`` run ``touch marker``."""
    marker = tmp_path / "marker"
    path = tmp_path / "crafted.zip"
    with zipfile.ZipFile(SHIPPED) as source, zipfile.ZipFile(path, "w") as target:
        for name in source.namelist():
            content = source.read(name)
            if name == "data":
                data = json.loads(content)
                for key in keys:
                    data[key] = _payload(marker)
                content = json.dumps(data).encode()
            target.writestr(name, content)
    return path, marker


def _one_error_line(capsys, prog: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"{prog}: error: "), err
    return err[0]


def _exit_code(main, argv) -> int:
    try:
        return main(argv)
    except SystemExit as stop:
        return stop.code


def test_the_payload_does_run_code_when_unpickled(tmp_path):
    # The crafted files below are real attacks: SB3's own loader runs them.
    from stable_baselines3 import PPO

    path, marker = _crafted(tmp_path, "learning_rate")
    try:
        PPO.load(path, device="cpu")
    except Exception:  # noqa: BLE001  the payload's return value breaks the load later
        pass
    assert marker.exists()


def test_a_crafted_policy_class_is_refused_and_runs_nothing(tmp_path):
    path, marker = _crafted(tmp_path, "policy_class")
    with pytest.raises(ValueError, match="policy class is not a plain class reference"):
        load_model(path)
    assert not marker.exists()


def test_crafted_entries_elsewhere_are_never_unpickled(tmp_path):
    path, marker = _crafted(tmp_path, "_last_obs", "learning_rate", "some_other_entry")
    model = load_model(path)  # to act: the entries are not needed and are left out
    assert not marker.exists()
    assert model.policy is not None
    from stable_baselines3 import PPO

    with pytest.raises(ValueError, match="needs unpickling to continue training"):
        load_for_training(PPO, path)
    assert not marker.exists()


def test_eval_refuses_a_crafted_model_in_one_line(tmp_path, capsys):
    path, marker = _crafted(tmp_path, "policy_class")
    argv = ["--scenario", "demo", "--agents", str(path), "--episodes", "1", "--workers", "1"]
    argv += ["--set", "grid_size=7", "--set", "max_steps=3", "--out", str(tmp_path / "out")]
    assert _exit_code(evaluate.main, argv) == 2
    assert "is not a SATGraph model file" in _one_error_line(capsys, "satgraph-eval")
    assert not marker.exists()


def test_train_refuses_a_crafted_model_to_continue(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path, marker = _crafted(tmp_path, "some_other_entry")
    argv = ["--algo", "ppo", "--env", "SATGraph-SAT-v0", "-i", str(path), "-n", "8"]
    argv += ["--env-kwargs", "grid_size:7", "-f", str(tmp_path / "logs")]
    assert _exit_code(train.main, argv) == 2
    line = _one_error_line(capsys, "satgraph-train")
    assert "needs unpickling" in line and "--trust-pickle" in line
    assert not marker.exists()


def test_pickled_global_reads_only_plain_references():
    plain = base64.b64encode(pickle.dumps(Path)).decode()
    assert pickled_global(plain) == ("pathlib", "Path")
    call = base64.b64encode(pickle.dumps(_RunsCode("true"))).decode()
    assert pickled_global(call) is None
    assert pickled_global("not base64 !") is None


@pytest.mark.parametrize("name", ["hetero-sat", "gcn-sat", "hetero-sat-team"])
def test_shipped_models_act_as_with_sb3s_loader(name):
    from stable_baselines3 import PPO

    from tests.conftest import random_walk_observations

    path = model_path(name)
    safe, trusted = load_model(path), PPO.load(path, device="cpu")
    extractor = safe.policy.features_extractor
    assert safe.observation_space == trusted.observation_space
    assert safe.action_space == trusted.action_space
    options = {"observation_channels": list(extractor.observation_channels)}
    _, observations = random_walk_observations(6, seed=3, **options)
    batch = {k: np.stack([o[k] for o in observations]) for k in observations[0]}
    if extractor.team_column:
        from sb3_satgraph.envs.observation import OTHER_ROBOTS

        batch["x"] = np.insert(batch["x"], OTHER_ROBOTS, 0.0, axis=-1)
    for deterministic in (True,):
        np.testing.assert_array_equal(
            safe.policy.predict_graph(batch, deterministic=deterministic),
            trusted.policy.predict_graph(batch, deterministic=deterministic),
        )
    assert load_model(path, trust_pickle=True).policy is not None


@pytest.mark.parametrize(
    "name", ["../models/hetero-sat", "../../elsewhere/x", "/tmp/x", "a/b", "..", ""]
)
def test_shipped_names_cannot_leave_the_models_folder(name):
    with pytest.raises(ValueError, match="name must be the name of a shipped model"):
        load_pretrained(name)


def test_learned_agent_names_cannot_leave_the_models_folder():
    from sb3_satgraph.evaluation.agents import learned_model_paths

    with pytest.raises(ValueError, match="shipped model"):
        learned_model_paths("hetero:../../x")


def _cartpole_zip(tmp_path: Path) -> Path:
    import gymnasium as gym
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", gym.make("CartPole-v1"), n_steps=8, batch_size=8, device="cpu")
    model.save(tmp_path / "cartpole.zip")
    return tmp_path / "cartpole.zip"


@pytest.mark.parametrize("kind", ["empty", "truncated", "not a zip", "cartpole", "no weights"])
def test_files_that_are_not_satgraph_models_are_one_line_errors(tmp_path, kind, capsys):
    path = tmp_path / "model.zip"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(SHIPPED.read_bytes()[:5000])
    elif kind == "not a zip":
        path.write_text("hello")
    elif kind == "cartpole":
        path = _cartpole_zip(tmp_path)
    else:
        with zipfile.ZipFile(SHIPPED) as source, zipfile.ZipFile(path, "w") as target:
            target.writestr("data", source.read("data"))
    with pytest.raises(ValueError, match="is not a SATGraph model file") as error:
        read_model_zip(path)
    assert "\n" not in str(error.value)
    argv = ["--scenario", "demo", "--agents", str(path), "--episodes", "1", "--workers", "1"]
    argv += ["--out", str(tmp_path / "out")]
    assert _exit_code(evaluate.main, argv) == 2
    assert "is not a SATGraph model file" in _one_error_line(capsys, "satgraph-eval")


def test_a_copied_model_loads_like_the_shipped_one(tmp_path):
    copy = tmp_path / "mine.zip"
    shutil.copy(SHIPPED, copy)  # no .json beside it: the policy class picks the algorithm
    model = load_model(copy)
    assert type(model).__name__ == "PPO"


def test_yaml_is_read_safely(tmp_path):
    marker = tmp_path / "marker"
    crafted = f"!!python/object/apply:os.system ['touch {marker}']\n"
    import yaml

    with pytest.raises(yaml.YAMLError):
        load_yaml(crafted)
    # rl-zoo's own run files (args.yml, config.yml) are OrderedDicts: still readable.
    from collections import OrderedDict

    assert load_yaml(yaml.dump(OrderedDict(env="X", n=3))) == OrderedDict(env="X", n=3)
    from sb3_satgraph.training.zoo import register_with_zoo

    register_with_zoo()
    import rl_zoo3.utils

    with pytest.raises(yaml.YAMLError):
        rl_zoo3.utils.yaml.load(crafted, Loader=rl_zoo3.utils.yaml.UnsafeLoader)
    assert not marker.exists()


def test_enjoy_loads_without_unpickling(tmp_path, monkeypatch):
    from sb3_satgraph.cli import enjoy

    path, marker = _crafted(tmp_path, "_last_obs")
    from stable_baselines3 import PPO

    model = enjoy._SafeAlgo(PPO).load(str(path), custom_objects={"lr_schedule": None})
    assert model.policy is not None and not marker.exists()
