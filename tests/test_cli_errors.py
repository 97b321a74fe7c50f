"""Issue 12 items 2 (checkpoints), 5 and 7: user mistakes end in one ``prog: error:``
line and exit status 2; Ctrl-C in a line saying how to resume."""

from __future__ import annotations

import os
import platform
import signal
import socket
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from sb3_satgraph.cli import demo, enjoy, evaluate, train
from sb3_satgraph.evaluation import harness
from sb3_satgraph.training.zoo import (
    SAMPLED_GNNS,
    _convert_graph_ppo_params,
    _sample_graph_ppo_params,
    latest_checkpoint,
)

SMALL = ["--set", "grid_size=7", "--set", "max_steps=5", "--episodes", "1", "--workers", "1"]


def _exit_code(main, argv) -> int:
    try:
        code = main(argv)
    except SystemExit as stop:
        code = stop.code
    return code


def _one_error_line(capsys, prog: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"{prog}: error: "), err
    assert "Traceback" not in err[0]
    return err[0]


def _checkpoint(path):
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", "{}")


# Item 2: damaged checkpoints are skipped by name; a bare --resume is an error.
def test_resume_skips_damaged_checkpoints(tmp_path, capsys):
    _checkpoint(tmp_path / "rl_model_100_steps.zip")
    (tmp_path / "rl_model_200_steps.zip").write_bytes(b"")  # killed during the save
    (tmp_path / "rl_model_300_steps.zip").write_bytes(b"PK\x03\x04 truncated")
    path, steps = latest_checkpoint(tmp_path)
    assert steps == 100 and path.name == "rl_model_100_steps.zip"
    err = capsys.readouterr().err
    assert "rl_model_200_steps.zip" in err and "rl_model_300_steps.zip" in err
    (tmp_path / "rl_model_100_steps.zip").write_bytes(b"")
    with pytest.raises(ValueError, match="no valid checkpoint"):
        latest_checkpoint(tmp_path)


def test_bare_resume_and_resume_under_another_env_are_errors(tmp_path, capsys):
    argv = ["--env", "SATGraph-SAT-v0", "-n", "100"]
    assert _exit_code(train.main, [*argv, "--resume"]) == 2
    assert "--resume needs the run folder" in _one_error_line(capsys, "satgraph-train")
    run = tmp_path / "SATGraph-Track-v0_1"
    run.mkdir()
    _checkpoint(run / "rl_model_64_steps.zip")
    assert _exit_code(train.main, [*argv, "--resume", str(run)]) == 2
    assert "run of SATGraph-Track-v0" in _one_error_line(capsys, "satgraph-train")


# Item 5: every command's ordinary mistakes.
@pytest.mark.parametrize(
    ("params", "message"),
    [
        ("foo:1", "unknown hyperparameter 'foo'"),
        ("learning_rate:abc", "learning_rate:abc"),
        ("n_steps:-1", "n_steps"),
    ],
)
def test_train_reports_bad_hyperparameters(tmp_path, capsys, params, message):
    argv = ["--env", "SATGraph-SAT-v0", "-f", str(tmp_path), "--eval-freq", "-1", "-n", "64"]
    argv += ["--env-kwargs", "grid_size:7", "max_steps:10", "-params", "n_envs:1", params]
    assert _exit_code(train.main, argv) == 2
    assert message in _one_error_line(capsys, "satgraph-train")


def test_train_reports_missing_config_and_checkpoint(tmp_path, capsys):
    assert _exit_code(train.main, ["--algo", "dqn", "--env", "SATGraph-SAT-v0"]) == 2
    assert "no zoo config" in _one_error_line(capsys, "satgraph-train")
    argv = ["--env", "SATGraph-SAT-v0", "--resume", str(tmp_path)]
    assert _exit_code(train.main, argv) == 2
    assert "no checkpoint" in _one_error_line(capsys, "satgraph-train")


def test_enjoy_reports_a_missing_folder(tmp_path, capsys):
    argv = ["--env", "SATGraph-SAT-v0", "-f", str(tmp_path / "missing"), "--no-render"]
    assert _exit_code(enjoy.main, argv) == 2
    assert "not found" in _one_error_line(capsys, "satgraph-enjoy")


@pytest.mark.parametrize(
    "argv", [["--steps", "0"], ["--workers", "0"], ["--episodes", "0"], ["--workers", "-1"]]
)
def test_demo_reports_bad_numbers(tmp_path, capsys, argv):
    assert _exit_code(demo.main, ["--out", str(tmp_path), *argv]) == 2
    _one_error_line(capsys, "satgraph-demo")


def test_eval_reports_a_bad_out(tmp_path, capsys):
    file = tmp_path / "file"
    file.write_text("")
    for out in (file, file / "below"):
        argv = ["--scenario", "demo", "--agents", "random", *SMALL, "--out", str(out)]
        assert _exit_code(evaluate.main, argv) == 2
        assert "out:" in _one_error_line(capsys, "satgraph-eval")


def test_ctrl_c_says_how_to_resume(tmp_path, capsys, monkeypatch):
    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(harness, "evaluate", interrupt)
    argv = ["--scenario", "demo", "--agents", "random", "--out", str(tmp_path)]
    assert _exit_code(evaluate.main, argv) == 130
    assert "run the same command again to resume" in capsys.readouterr().err
    monkeypatch.setattr(demo, "evaluate", interrupt)
    assert _exit_code(demo.main, ["--out", str(tmp_path)]) == 130
    assert "resume" in capsys.readouterr().err
    monkeypatch.setattr(train, "register_with_zoo", interrupt)
    assert _exit_code(train.main, ["--env", "SATGraph-SAT-v0"]) == 130
    err = capsys.readouterr().err
    assert "--resume" in err and "Traceback" not in err


# Item 7.
@pytest.mark.parametrize(("option", "value"), [("--workers", "0"), ("--workers", "-1")])
def test_eval_rejects_worker_counts_below_one(tmp_path, capsys, option, value):
    argv = ["--scenario", "demo", "--agents", "random", "--out", str(tmp_path), option, value]
    assert _exit_code(evaluate.main, argv) == 2
    assert "--workers" in _one_error_line(capsys, "satgraph-eval")
    with pytest.raises(ValueError, match="workers"):
        harness.evaluate("demo", agents=["random"], workers=int(value), out=tmp_path)


def test_eval_rejects_empty_agents(tmp_path, capsys):
    for agents in ("", ","):
        argv = ["--scenario", "demo", "--agents", agents, "--out", str(tmp_path)]
        assert _exit_code(evaluate.main, argv) == 2
        assert "--agents" in _one_error_line(capsys, "satgraph-eval")
    with pytest.raises(ValueError, match="agents"):
        harness.evaluate("demo", agents=[], out=tmp_path)


def test_summary_header_names_the_size_run(tmp_path, capsys):
    argv = ["--scenario", "demo", "--agents", "random", *SMALL, "--out", str(tmp_path)]
    assert _exit_code(evaluate.main, [*argv, "--no-plots"]) == 0
    header = (tmp_path / "summary.md").read_text().split("\n\n")[1]
    assert "7x7" in header and "15x15" not in header and "grid_size=7" in header


def test_bad_point_fails_before_any_episode(tmp_path, capsys, monkeypatch):
    def no_run(*args, **kwargs):
        raise AssertionError("episodes started")

    monkeypatch.setattr(harness, "run_tasks", no_run)
    argv = ["--scenario", "demo", "--agents", "random", "--set", "max_nodes=10"]
    assert _exit_code(evaluate.main, [*argv, "--out", str(tmp_path)]) == 2
    assert "max_nodes=10" in _one_error_line(capsys, "satgraph-eval")


def test_dead_ray_address_fails_fast(tmp_path, capsys):
    with socket.socket() as probe:  # a port that nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    argv = ["--scenario", "demo", "--agents", "random", *SMALL, "--backend", "ray"]
    argv += ["--address", f"127.0.0.1:{port}", "--out", str(tmp_path)]
    assert _exit_code(evaluate.main, argv) == 2
    assert "no Ray cluster answers" in _one_error_line(capsys, "satgraph-eval")


def test_optuna_sampler_draws_gnn_not_mlp_dimensions():
    optuna = pytest.importorskip("optuna")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    drawn = set()
    for _ in range(12):
        trial = study.ask()
        params = _sample_graph_ppo_params(trial, 4, 2, {})
        assert "net_arch" not in trial.params and "activation_fn" not in trial.params
        assert set(params["policy_kwargs"]) == {"gnn", "hidden_dim"}
        assert _convert_graph_ppo_params(trial.params) == params
        drawn.add(trial.params["gnn"])
        study.tell(trial, 0.0)
    assert drawn == set(SAMPLED_GNNS)


def test_ctrl_c_with_worker_processes_prints_no_traceback(tmp_path):
    # A real SIGINT to the whole process group, as a terminal's Ctrl-C sends it.
    command = [str(Path(sys.executable).parent / "satgraph-eval"), "--scenario", "demo"]
    command += ["--agents", "random", "--episodes", "4000", "--workers", "2", "--no-plots"]
    command += ["--set", "grid_size=7", "--set", "max_steps=200", "--out", str(tmp_path)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    # A shell that runs the tests in the background leaves SIGINT ignored, and children
    # inherit that: restore the default so that the command sees the Ctrl-C.
    process = subprocess.Popen(
        command,
        start_new_session=True,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob("episodes/*/*/*.npz")) and time.monotonic() < deadline:
        time.sleep(0.2)  # until the workers are running episodes
    os.killpg(process.pid, signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-2000:]
    assert "run the same command again to resume" in err
    # Stopped, not left to play on: far from all 4000 episodes were written. (No timing
    # assertion: the CI machine's load must not decide the test.)
    assert len(list(tmp_path.glob("episodes/*/*/*.npz"))) < 4000


def _tunables_seen(env: dict) -> str:
    code = (
        "import os; from sb3_satgraph.cli import restart_with_tuned_allocator; "
        "restart_with_tuned_allocator(); print(os.environ.get('GLIBC_TUNABLES'))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


@pytest.mark.skipif(
    not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc",
    reason="the allocator settings are glibc's",
)
def test_commands_restart_once_with_the_allocator_settings():
    from sb3_satgraph.cli import ALLOCATOR_TUNABLES

    env = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", "SATGRAPH_ALLOCATOR")}
    assert _tunables_seen(env) == ALLOCATOR_TUNABLES
    assert _tunables_seen({**env, "GLIBC_TUNABLES": "glibc.malloc.check=0"}) == (
        "glibc.malloc.check=0"
    )
    assert _tunables_seen({**env, "SATGRAPH_ALLOCATOR": "default"}) == "None"
