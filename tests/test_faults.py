"""Issue 24 items 3-5: Ray stays on localhost, one writer per ``--out``, signals, bounds
and failed writes end in one line."""

from __future__ import annotations

import errno
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sb3_satgraph.cli import evaluate, imitate, sigterm_as_ctrl_c, train
from sb3_satgraph.evaluation import harness, runner
from sb3_satgraph.pretrained import model_path

SMALL = ["--set", "grid_size=7", "--set", "max_steps=3", "--episodes", "1", "--workers", "1"]


def _exit_code(main, argv) -> int:
    try:
        return main(argv)
    except SystemExit as stop:
        return stop.code


def _one_error_line(capsys, prog: str) -> str:
    # The progress bar (stderr) is not an error line; everything else must be one line.
    lines = capsys.readouterr().err.strip().splitlines()
    err = [line for line in lines if line.strip() and not line.startswith("episodes")]
    assert len(err) == 1 and err[0].startswith(f"{prog}: error: "), err
    return err[0]


def _eval(tmp_path: Path, *agents: str, out: Path | None = None) -> list[str]:
    out = out or tmp_path / "out"
    return ["--scenario", "demo", "--agents", ",".join(agents), *SMALL, "--out", str(out)]


# Item 3: Ray.
def test_local_ray_listens_on_loopback_only_unless_asked():
    options = runner.ray_init_options(None)
    assert options["_node_ip_address"] == "127.0.0.1" and options["include_dashboard"] is False
    assert "_node_ip_address" not in runner.ray_init_options(None, listen_all=True)
    assert "_node_ip_address" not in runner.ray_init_options("10.0.0.5:6379")
    assert runner.ray_init_options("10.0.0.5:6379")["include_dashboard"] is False


def _server(reply: bytes | None) -> tuple[socket.socket, int]:
    """A TCP server on a free port that accepts and sends ``reply`` (None: nothing)."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()

    def serve() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            if reply:
                conn.sendall(reply)
            threading.Timer(10, conn.close).start()

    threading.Thread(target=serve, daemon=True).start()
    return server, server.getsockname()[1]


@pytest.mark.parametrize("reply", [None, b"HTTP/1.1 400 Bad Request\r\n\r\n"])
def test_an_address_that_is_not_ray_fails_fast(reply, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(harness, "RAY_CONNECT_TIMEOUT_S", 1.0)
    server, port = _server(reply)
    try:
        start = time.monotonic()
        with pytest.raises(ValueError, match="is not a Ray cluster"):
            harness.check_ray_address(f"127.0.0.1:{port}", timeout=1.0)
        assert time.monotonic() - start < 5
        argv = [*_eval(tmp_path, "random"), "--backend", "ray", "--address", f"127.0.0.1:{port}"]
        assert _exit_code(evaluate.main, argv) == 2
        assert "is not a Ray cluster" in _one_error_line(capsys, "satgraph-eval")
    finally:
        server.close()


def test_a_grpc_server_passes_the_probe():
    # An HTTP/2 server's first frame is SETTINGS (type 4).
    server, port = _server(b"\x00\x00\x00\x04\x00\x00\x00\x00\x00")
    try:
        harness.check_ray_address(f"127.0.0.1:{port}", timeout=2.0)
    finally:
        server.close()


# Item 4: one writer per --out.
def test_a_second_run_into_a_busy_out_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    with harness.out_lock(out):
        assert _exit_code(evaluate.main, _eval(tmp_path, "random", out=out)) == 2
        line = _one_error_line(capsys, "satgraph-eval")
        assert "is in use by another run" in line and str(os.getpid()) in line
    # Released with its holder: the folder is free again.
    assert _exit_code(evaluate.main, _eval(tmp_path, "random", out=out)) == 0


def test_tables_use_only_files_of_this_runs_key(tmp_path):
    harness.evaluate(
        "demo",
        ["random"],
        episodes=1,
        out=tmp_path,
        workers=1,
        progress=False,
        make_plots=False,
        overrides={"grid_size": 7, "max_steps": 3},
    )
    (episode,) = tmp_path.glob("episodes/*/*/*.npz")
    with pytest.raises(ValueError, match="written with other settings"):
        runner.load_result(episode, key="another run's key")


@pytest.mark.parametrize("agents", [("random", "random"), ("a b.zip", "a_b.zip")])
def test_duplicate_agents_and_slug_collisions_are_refused(tmp_path, monkeypatch, agents):
    monkeypatch.chdir(tmp_path)
    for name in agents:
        if name.endswith(".zip"):
            shutil.copy(model_path("gcn-sat"), tmp_path / name)
    with pytest.raises(ValueError, match="listed twice|would share the result folder"):
        harness.evaluate("demo", list(agents), episodes=1, out=tmp_path / "out", workers=1)


# Item 5: signals, bounds, writes.
def test_sigterm_is_ctrl_c():
    restore = sigterm_as_ctrl_c()
    try:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)
    finally:
        restore()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_train_interrupted_during_learning_exits_130(tmp_path, monkeypatch, capsys):
    import argparse

    import rl_zoo3.train
    from rl_zoo3.exp_manager import ExperimentManager

    class Env:
        def close(self) -> None:
            pass

    class Model:
        num_timesteps, env = 42, Env()

        def learn(self, *args, **kwargs):
            raise KeyboardInterrupt  # rl-zoo's learn catches it and saves the model

    def fake_train() -> None:
        # rl-zoo's train(), reduced to building the manager by its module-level name.
        manager = rl_zoo3.train.ExperimentManager(
            argparse.Namespace(), "ppo", "SATGraph-SAT-v0", str(tmp_path)
        )
        manager.setup_experiment()  # rl-zoo's setup, stubbed below
        manager.n_timesteps = 10
        manager.learn(Model())

    monkeypatch.setattr(ExperimentManager, "setup_experiment", lambda self: None)
    monkeypatch.setattr(rl_zoo3.train, "train", fake_train)
    assert _exit_code(train.main, ["--env", "SATGraph-SAT-v0"]) == 130
    assert "interrupted at step 42" in capsys.readouterr().err
    assert rl_zoo3.train.ExperimentManager is ExperimentManager  # put back


def test_workers_die_with_their_parent_killed_with_sigkill(tmp_path):
    script = textwrap.dedent(
        """
        import os, sys, time
        from concurrent.futures import ProcessPoolExecutor
        from multiprocessing import get_context
        from sb3_satgraph.evaluation.runner import init_worker

        if __name__ == "__main__":
            with ProcessPoolExecutor(1, mp_context=get_context("spawn"),
                                     initializer=init_worker,
                                     initargs=(os.getpid(),)) as pool:
                print(pool.submit(os.getpid).result(), flush=True)
                time.sleep(600)
        """
    )
    path = tmp_path / "parent.py"
    path.write_text(script)
    parent = subprocess.Popen([sys.executable, str(path)], stdout=subprocess.PIPE, text=True)
    worker = int(parent.stdout.readline())
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait(timeout=30)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            return
        # A zombie (dead, not yet reaped by init) counts as gone.
        stat = Path(f"/proc/{worker}/stat")
        if stat.exists() and stat.read_text().split()[2] == "Z":
            return
        time.sleep(0.2)
    os.kill(worker, signal.SIGKILL)
    pytest.fail("the worker outlived its parent")


def test_episodes_are_bounded(tmp_path, capsys):
    argv = [*_eval(tmp_path, "random"), "--episodes", "100000000"]
    start = time.monotonic()
    assert _exit_code(evaluate.main, argv) == 2
    assert f"between 1 and {harness.MAX_EPISODES}" in _one_error_line(capsys, "satgraph-eval")
    assert time.monotonic() - start < 10


def test_a_full_disk_is_one_line_and_leaves_no_tmp_file(tmp_path, capsys, monkeypatch):
    real = np.savez

    def full(file, *args, **kwargs):
        Path(file).write_bytes(b"partial")  # what a full disk leaves
        raise OSError(errno.ENOSPC, "No space left on device", str(file))

    monkeypatch.setattr(runner.np, "savez", full)
    out = tmp_path / "out"
    assert _exit_code(evaluate.main, _eval(tmp_path, "random", out=out)) == 2
    line = _one_error_line(capsys, "satgraph-eval")
    assert "No space left on device" in line and str(out) in line
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]
    monkeypatch.setattr(runner.np, "savez", real)


def test_a_read_only_out_is_one_line(tmp_path, capsys, monkeypatch):
    import pandas as pd

    def read_only(self, path, *args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(pd.DataFrame, "to_csv", read_only)
    assert _exit_code(evaluate.main, _eval(tmp_path, "random")) == 2
    line = _one_error_line(capsys, "satgraph-eval")
    assert "Permission denied" in line and "cannot write" in line


def test_imitate_refuses_an_infinite_learning_rate(tmp_path, capsys):
    argv = ["--env", "SATGraph-SAT-v0", "--lr", "inf", "--out", str(tmp_path / "m.zip")]
    assert _exit_code(imitate.main, argv) == 2
    assert "learning_rate must be a finite number" in _one_error_line(capsys, "satgraph-imitate")


@pytest.mark.parametrize("storage", ["nosuchdb://nowhere", "sqlite:////no/such/folder/x.db"])
def test_a_bad_optuna_storage_is_one_line(tmp_path, capsys, monkeypatch, storage):
    monkeypatch.chdir(tmp_path)
    argv = ["--algo", "ppo", "--env", "SATGraph-SAT-v0", "-optimize", "--storage", storage]
    argv += ["--study-name", "s", "-n", "8"]
    assert _exit_code(train.main, argv) == 2
    assert "--storage" in _one_error_line(capsys, "satgraph-train")
