"""``satgraph-train``: rl-zoo3's ``train`` with the SATGraph envs, policies and configs.

Every rl-zoo option works (``--algo``, ``--env``, ``-n``, ``--seed``, ``--eval-freq``,
``--save-freq``, ``-i``, ``-tb``, ``--env-kwargs``, ``--progress``, ``-optimize``,
``--storage``, ...); ``--conf-file`` defaults to the package's ``zoo_configs/<algo>.yml``
and also takes the name of a packaged config (``--conf-file ppo_finetune``: the recipe
for fine-tuning a model from ``satgraph-imitate`` with ``-i``).
One option of ours:

``--resume RUN_FOLDER``
    Continue an interrupted run from its newest ``rl_model_<steps>_steps.zip`` checkpoint
    (written with ``--save-freq``) for the steps still missing from ``-n`` (or the
    config's ``n_timesteps``), counting on from the checkpoint's step.
"""

from __future__ import annotations

import sys
from pathlib import Path

import yaml

from sb3_satgraph.training.zoo import (
    continue_step_count,
    default_config,
    latest_checkpoint,
    register_with_zoo,
    resolve_config,
)


def _option(argv: list[str], *names: str) -> str | None:
    for i, arg in enumerate(argv):
        for name in names:
            if arg == name and i + 1 < len(argv):
                return argv[i + 1]
            if arg.startswith(name + "="):
                return arg.split("=", 1)[1]
    return None


def _drop_option(argv: list[str], *names: str) -> list[str]:
    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg in names:
            skip = True
        elif not any(arg.startswith(name + "=") for name in names):
            out.append(arg)
    return out


def build_zoo_argv(argv: list[str]) -> list[str]:
    """rl-zoo's command line for ours: default config, and ``--resume`` resolved."""
    argv = list(argv)
    resume = _option(argv, "--resume")
    argv = _drop_option(argv, "--resume")
    algo = _option(argv, "--algo") or "ppo"
    conf = _option(argv, "--conf-file", "-conf", "--conf")
    if conf is None:
        conf = str(default_config(algo))
        argv += ["--conf-file", conf]
    elif not Path(conf).is_file():
        # A packaged config by name (e.g. `--conf-file ppo_finetune`).
        conf = str(resolve_config(conf))
        argv = _drop_option(argv, "--conf-file", "-conf", "--conf") + ["--conf-file", conf]
    if resume is not None:
        checkpoint, done = latest_checkpoint(resume)
        total = _option(argv, "-n", "--n-timesteps")
        if total is None:
            env_id = _option(argv, "--env") or "CartPole-v1"
            with open(conf) as f:
                config = yaml.load(f, Loader=yaml.UnsafeLoader)
            if env_id not in config:
                raise ValueError(f"--resume: {conf} has no entry for {env_id}; pass -n")
            total = config[env_id]["n_timesteps"]
        remaining = int(float(total)) - done
        if remaining <= 0:
            raise ValueError(f"--resume: {checkpoint} already has {done} >= {total} steps")
        argv = _drop_option(argv, "-n", "--n-timesteps", "-i", "--trained-agent")
        argv += ["-i", str(checkpoint), "-n", str(remaining)]
        print(f"resuming {checkpoint} at step {done}: {remaining} steps to go")
        continue_step_count()
    return argv


def main(argv: list[str] | None = None) -> None:
    zoo_argv = build_zoo_argv(sys.argv[1:] if argv is None else argv)
    register_with_zoo()
    from rl_zoo3.train import train

    sys.argv = ["satgraph-train", *zoo_argv]
    train()


if __name__ == "__main__":
    main()
