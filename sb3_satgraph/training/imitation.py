"""Learning from the planners: behaviour cloning and DAgger on SB3's policy API.

A teacher (any harness agent: ``greedy``, ``nbv3``, a saved model, ...) labels every
state the learner visits with the move it would make. Round 0 is behaviour cloning (the
teacher drives); in round ``k >= 1`` each move is the teacher's with probability
``beta_decay ** k`` and the student's (sampled from its policy) otherwise, so the dataset
grows with the states the student itself reaches (DAgger, Ross et al. 2011). After each
round the student is fitted on everything labelled so far with

    loss = -log pi(a_teacher | s) + vf_coef * (V(s) - G(s))^2

through ``policy.evaluate_actions`` (masked cross-entropy: masked moves have logit -1e8
inside the network), where ``G`` is the discounted return of the training reward from
``s`` to the end of its episode. The value regression gives PPO fine-tuning a critic that
is not blind at its first update.

Everything a round produces is written to ``work_dir`` (``round-<k>.npz`` with the
labelled states, ``student-<k>.zip`` after fitting, ``log.jsonl``), so a killed run
resumes at the round it was in; a round is a pure function of the config and the
student that enters it, so a resumed run equals an uninterrupted one.

The ``imitation`` package is not used: it pins stable-baselines3 2.2 and gymnasium 0.29.
"""

from __future__ import annotations

import json
import os
import time
import zipfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from torch.nn import functional as F

from sb3_satgraph.envs.observation import OBSERVATION_KEYS

#: Arrays of a labelled dataset: per state, and per episode graph (``graph`` indexes those).
_STATE_KEYS = ("x", "robot", "neighbors", "action_mask", "graph", "action", "return")
_GRAPH_KEYS = ("node_mask", "edge_index", "edge_mask")


@dataclass
class ImitationConfig:
    """Everything that determines an imitation run (saved as ``config.json``).

    Parameters
    ----------
    env_id : str
        A registered SATGraph id, e.g. ``"SATGraph-SAT-v0"``.
    expert : str
        The teacher: a harness agent name (``greedy``, ``nbv3``, ``hetero:sat``, a
        ``.zip``). ``greedy``, ``nbv1`` and ``nbv3`` plan with the env's reward weights
        ``w_search`` / ``w_track``.
    rounds : int
        Rounds of data collection and fitting (round 0 is behaviour cloning).
    steps_per_round : int
        Labelled states per round, at least; whole episodes are kept, so a round ends
        when every env finishes the episode it is in.
    n_envs : int
        Episodes played side by side (one batched student call per step).
    epochs : int
        Passes over the aggregated dataset after each round.
    batch_size : int
        Minibatch size of the fitting.
    learning_rate : float
        Adam step size of the fitting.
    beta_decay : float
        Probability that the teacher moves in round ``k`` is ``beta_decay ** k``.
    gamma : float
        Discount of the value targets (PPO's ``gamma``).
    vf_coef : float
        Weight of the value regression.
    max_grad_norm : float
        Gradient clipping, as SB3's PPO.
    seed : int
        Seeds the episodes, the mixture's coin flips, the student's sampling, the
        initial weights and the minibatch order.
    env_kwargs : dict
        Options of the env (``reward_scale``, ``observation_channels``, ...).
    policy_kwargs : dict
        Options of :class:`~sb3_satgraph.policies.SATGraphPolicy`.
    """

    env_id: str
    expert: str
    rounds: int = 4
    steps_per_round: int = 8000
    n_envs: int = 8
    epochs: int = 4
    batch_size: int = 256
    learning_rate: float = 1e-3
    beta_decay: float = 0.5
    gamma: float = 0.99
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    seed: int = 0
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        positive = ("rounds", "steps_per_round", "n_envs", "epochs", "batch_size")
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name in ("learning_rate", "max_grad_norm"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("beta_decay", "gamma"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if float(self.vf_coef) < 0:
            raise ValueError(f"vf_coef must be >= 0, got {self.vf_coef!r}")

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict (tuples become lists)."""
        return json.loads(json.dumps(asdict(self), default=list))


def make_env(config: ImitationConfig) -> gym.Env:
    """One env of the run (the unwrapped ``SATGraphEnv``: teachers read its world)."""
    import sb3_satgraph  # noqa: F401  (registers the ids)

    return gym.make(config.env_id, **config.env_kwargs).unwrapped


def make_student(config: ImitationConfig, env: gym.Env, **ppo_kwargs: Any):
    """A fresh PPO model with the graph policy, ready to be fitted and fine-tuned."""
    from stable_baselines3 import PPO

    from sb3_satgraph.policies import SATGraphPolicy
    from sb3_satgraph.training.buffers import GraphRolloutBuffer

    return PPO(
        SATGraphPolicy,
        env,
        policy_kwargs=dict(config.policy_kwargs),
        gamma=config.gamma,
        seed=config.seed,
        device="cpu",
        **{"rollout_buffer_class": GraphRolloutBuffer, **ppo_kwargs},
    )


def _round_seed(config: ImitationConfig, round_index: int, stream: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([config.seed, round_index, stream])


def _stack(observations: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {key: np.stack([o[key] for o in observations]) for key in OBSERVATION_KEYS}


def _teacher(config: ImitationConfig, env: gym.Env):
    """The teacher agent; a planner with reward weights plans with the env's (``greedy``
    on a ``w_track=3`` env pursues that reward, as the student will)."""
    from sb3_satgraph.evaluation.agents import make_agent

    teacher = make_agent(config.expert)
    if hasattr(teacher, "search_weight") and config.expert in ("greedy", "nbv1", "nbv3"):
        teacher.search_weight = env.config.w_search
        teacher.track_weight = env.config.w_track
    return teacher


def _discounted(rewards: list[float], gamma: float) -> np.ndarray:
    out = np.empty(len(rewards))
    running = 0.0
    for i in range(len(rewards) - 1, -1, -1):
        running = rewards[i] + gamma * running
        out[i] = running
    return out


def collect_round(
    model: Any,
    config: ImitationConfig,
    round_index: int,
    envs: list[gym.Env],
    on_step: Callable[[int], None] | None = None,
) -> dict[str, np.ndarray]:
    """Play whole episodes with the teacher/student mixture; label every state.

    Returns
    -------
    dict of numpy.ndarray
        The state arrays of :data:`_STATE_KEYS` and the graph arrays of
        :data:`_GRAPH_KEYS` (one row per episode; ``graph`` indexes them).
    """
    beta = config.beta_decay**round_index
    rng = np.random.default_rng(_round_seed(config, round_index, 0))
    th.manual_seed(int(rng.integers(2**31)))
    teachers = [_teacher(config, env) for env in envs]
    episode_seeds = _round_seed(config, round_index, 1)
    states: dict[str, list] = {key: [] for key in _STATE_KEYS}
    graphs: dict[str, list] = {key: [] for key in _GRAPH_KEYS}
    rewards: list[list[float]] = [[] for _ in envs]
    first_state = [0] * len(envs)

    def start(i: int) -> tuple[dict, dict, int]:
        seed = int(episode_seeds.spawn(1)[0].generate_state(1)[0])
        obs, info = envs[i].reset(seed=seed)
        teachers[i].reset(envs[i], seed)
        first_state[i] = len(states["action"])
        graphs_index = len(graphs["node_mask"])
        for key in _GRAPH_KEYS:
            graphs[key].append(obs[key])
        rewards[i] = []
        return obs, info, graphs_index

    current = [start(i) for i in range(len(envs))]
    active = list(range(len(envs)))
    while active:
        obs_batch = _stack([current[i][0] for i in active])
        student_moves = model.policy.predict_graph(obs_batch, deterministic=False)
        still = []
        for slot, i in enumerate(active):
            obs, info, graph = current[i]
            label = int(teachers[i].act(obs, info))
            move = label if rng.random() < beta else int(student_moves[slot])
            for key in ("x", "neighbors", "action_mask"):
                states[key].append(obs[key])
            states["robot"].append(obs["robot"])
            states["graph"].append(graph)
            states["action"].append(label)
            obs, reward, terminated, truncated, info = envs[i].step(move)
            rewards[i].append(float(reward))
            if on_step is not None:
                on_step(1)
            if terminated or truncated:
                states["return"].extend(_discounted(rewards[i], config.gamma))
                if len(states["action"]) >= config.steps_per_round:
                    continue
                current[i] = start(i)
            else:
                current[i] = (obs, info, graph)
            still.append(i)
        active = still
    data = {key: np.asarray(states[key]) for key in _STATE_KEYS}
    data["x"] = data["x"].astype(np.float32)
    data["robot"] = data["robot"].reshape(-1, 1).astype(np.float32)
    data["action"] = data["action"].astype(np.int64)
    data["return"] = data["return"].astype(np.float32)
    data["graph"] = data["graph"].astype(np.int64)
    for key in _GRAPH_KEYS:
        data[key] = np.stack(graphs[key])
    return data


def merge(datasets: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """One dataset from several rounds (graph indices renumbered)."""
    out: dict[str, list] = {key: [] for key in (*_STATE_KEYS, *_GRAPH_KEYS)}
    offset = 0
    for data in datasets:
        for key in _STATE_KEYS:
            out[key].append(data[key] + offset if key == "graph" else data[key])
        for key in _GRAPH_KEYS:
            out[key].append(data[key])
        offset += len(data["node_mask"])
    return {key: np.concatenate(values) for key, values in out.items()}


def batch_observation(data: dict[str, np.ndarray], index: np.ndarray) -> dict[str, th.Tensor]:
    """The padded observations of states ``index`` as tensors (SB3's layout)."""
    graph = data["graph"][index]
    arrays = {
        "x": data["x"][index],
        "robot": data["robot"][index],
        "neighbors": data["neighbors"][index],
        "action_mask": data["action_mask"][index],
        **{key: data[key][graph] for key in _GRAPH_KEYS},
    }
    return {key: th.as_tensor(arrays[key], dtype=th.float32) for key in OBSERVATION_KEYS}


def teacher_agreement(model: Any, data: dict[str, np.ndarray], batch_size: int = 512) -> dict:
    """Cross-entropy (nats) to the teacher's moves and how often the student's most likely
    move is the teacher's, on a labelled dataset (no gradient)."""
    policy = model.policy
    policy.set_training_mode(False)
    total, nll, agree = len(data["action"]), 0.0, 0
    with th.no_grad():
        for start in range(0, total, batch_size):
            index = np.arange(start, min(start + batch_size, total))
            obs = batch_observation(data, index)
            actions = th.as_tensor(data["action"][index])
            distribution = policy.get_distribution(obs).distribution
            nll -= float(distribution.log_prob(actions).sum())
            agree += int((distribution.probs.argmax(dim=1) == actions).sum())
    return {"cross_entropy": nll / total, "agreement": agree / total}


def fit(model: Any, data: dict[str, np.ndarray], config: ImitationConfig, round_index: int) -> dict:
    """Fit the student to the labelled states; returns the mean losses of the last epoch."""
    policy = model.policy
    policy.set_training_mode(True)
    for group in policy.optimizer.param_groups:
        group["lr"] = config.learning_rate
    rng = np.random.default_rng(_round_seed(config, round_index, 2))
    total = len(data["action"])
    for _ in range(config.epochs):
        order = rng.permutation(total)
        losses = {"policy_loss": 0.0, "value_loss": 0.0}
        for start in range(0, total, config.batch_size):
            index = order[start : start + config.batch_size]
            obs = batch_observation(data, index)
            actions = th.as_tensor(data["action"][index])
            returns = th.as_tensor(data["return"][index])
            values, log_prob, _ = policy.evaluate_actions(obs, actions)
            policy_loss = -log_prob.mean()
            value_loss = F.mse_loss(values.flatten(), returns)
            loss = policy_loss + config.vf_coef * value_loss
            policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(policy.parameters(), config.max_grad_norm)
            policy.optimizer.step()
            losses["policy_loss"] += policy_loss.item() * len(index) / total
            losses["value_loss"] += value_loss.item() * len(index) / total
    policy.set_training_mode(False)
    return losses


def _save_npz(data: dict[str, np.ndarray], path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **data)
    os.replace(tmp, path)  # atomic: a kill never leaves half a round


def _load_npz(path: Path) -> dict[str, np.ndarray] | None:
    try:
        with np.load(path) as loaded:
            return {key: loaded[key] for key in loaded.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        print(f"{path}: unreadable ({error}); collecting that round again")
        return None


def _check_config(config: ImitationConfig, work_dir: Path) -> None:
    saved_path = work_dir / "config.json"
    current = config.to_json()
    if saved_path.is_file():
        saved = json.loads(saved_path.read_text())
        # More rounds than a finished run is a continuation, not a different run.
        differ = sorted(k for k in current if k != "rounds" and saved.get(k) != current[k])
        if differ:
            details = ", ".join(f"{k}: {saved.get(k)!r} -> {current[k]!r}" for k in differ)
            raise ValueError(
                f"work_dir {work_dir} holds a run with other settings ({details}); "
                "use another --work-dir or delete it"
            )
    work_dir.mkdir(parents=True, exist_ok=True)
    saved_path.write_text(json.dumps(current, indent=2) + "\n")


def imitate(
    config: ImitationConfig,
    work_dir: str | Path,
    progress: bool = True,
    ppo_kwargs: dict[str, Any] | None = None,
):
    """Run (or resume) behaviour cloning + DAgger; return the fitted PPO model.

    Parameters
    ----------
    config : ImitationConfig
        The run.
    work_dir : path
        Where the rounds, the students after each round and ``log.jsonl`` go; a run
        already there is resumed (its settings must match, except ``rounds``).
    progress : bool
        A tqdm bar over the labelled states.
    ppo_kwargs : dict, optional
        Other PPO settings of the returned model (they only matter for fine-tuning).

    Returns
    -------
    stable_baselines3.PPO
        The student after the last round, with a value head fitted to the returns.
    """
    from stable_baselines3 import PPO
    from tqdm import tqdm

    import sb3_satgraph.policies  # noqa: F401  (the policy class of saved students)

    work_dir = Path(work_dir)
    _check_config(config, work_dir)
    th.manual_seed(config.seed)
    envs = [make_env(config) for _ in range(config.n_envs)]
    done_rounds = [k for k in range(config.rounds) if (work_dir / f"student-{k}.zip").is_file()]
    first = max(done_rounds) + 1 if done_rounds else 0
    if first:
        model = PPO.load(work_dir / f"student-{first - 1}.zip", env=None, device="cpu")
    else:
        model = make_student(config, envs[0], **(ppo_kwargs or {}))
    datasets = []
    for k in range(first):
        data = _load_npz(work_dir / f"round-{k}.npz")
        if data is None:
            raise ValueError(f"work_dir {work_dir}: round-{k}.npz is damaged; delete the folder")
        datasets.append(data)
    bar = tqdm(
        total=config.steps_per_round * (config.rounds - first),
        desc="imitate",
        unit="state",
        disable=not progress,
    )
    for k in range(first, config.rounds):
        start = time.time()
        path = work_dir / f"round-{k}.npz"
        data = _load_npz(path) if path.is_file() else None
        if data is None:
            data = collect_round(model, config, k, envs, on_step=bar.update)
            _save_npz(data, path)
        else:
            bar.update(len(data["action"]))
        before = teacher_agreement(model, data)
        datasets.append(data)
        losses = fit(model, merge(datasets), config, k)
        after = teacher_agreement(model, data)
        model.save(work_dir / f"student-{k}.zip")
        entry = {
            "round": k,
            "beta": config.beta_decay**k,
            "states": int(len(data["action"])),
            "dataset": int(sum(len(d["action"]) for d in datasets)),
            "cross_entropy_before": before["cross_entropy"],
            "agreement_before": before["agreement"],
            "cross_entropy_after": after["cross_entropy"],
            "agreement_after": after["agreement"],
            **losses,
            "wall_clock_s": round(time.time() - start, 1),
        }
        with open(work_dir / "log.jsonl", "a") as f:
            f.write(json.dumps(entry) + "\n")
        bar.set_postfix(ce=f"{after['cross_entropy']:.3f}", agree=f"{after['agreement']:.2f}")
    bar.close()
    return model


def read_log(work_dir: str | Path) -> list[dict[str, Any]]:
    """The per-round entries of ``log.jsonl`` (the last entry of each round wins)."""
    path = Path(work_dir) / "log.jsonl"
    if not path.is_file():
        return []
    entries: dict[int, dict] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            entry = json.loads(line)
            entries[entry["round"]] = entry
    return [entries[k] for k in sorted(entries)]
