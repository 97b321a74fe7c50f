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
import shutil
import time
import zipfile
from collections.abc import Callable, Iterator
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
    initial_model : str, optional
        The student before round 0: a shipped model's name (``hetero-sat``) or a
        ``.zip``, instead of fresh weights (its own network options are used, not
        ``policy_kwargs``). A single-robot model on the team env starts as independent
        play (:func:`~sb3_satgraph.training.team.team_model_from_single`).
    env_mixture : list of dict
        Chunk ``i`` of every round plays ``env_kwargs`` updated by
        ``env_mixture[i % len(env_mixture)]`` (e.g. team sizes, obstacles), so one
        dataset covers several set-ups; they must share the observation's padding.
        Empty: every chunk plays ``env_kwargs``.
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
    initial_model: str | None = None
    env_mixture: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.initial_model is not None and (
            not isinstance(self.initial_model, str) or not self.initial_model
        ):
            raise ValueError(
                "initial_model must be a shipped model's name or a .zip path, got "
                f"{self.initial_model!r}"
            )
        if not isinstance(self.env_mixture, (list, tuple)) or not all(
            isinstance(entry, dict) for entry in self.env_mixture
        ):
            raise ValueError(
                "env_mixture must be a list of dicts of env options (one per chunk, "
                f"cycled), got {self.env_mixture!r}"
            )
        self.env_mixture = [dict(entry) for entry in self.env_mixture]
        positive = ("rounds", "steps_per_round", "n_envs", "epochs", "batch_size")
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name in ("learning_rate", "max_grad_norm"):
            # inf passes "> 0" and turns every weight into NaN in the first step.
            if not 0 < float(getattr(self, name)) < float("inf"):
                raise ValueError(f"{name} must be a finite number > 0, got {getattr(self, name)!r}")
        for name in ("beta_decay", "gamma"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if float(self.vf_coef) < 0:
            raise ValueError(f"vf_coef must be >= 0, got {self.vf_coef!r}")

    def to_json(self) -> dict[str, Any]:
        """A JSON-able dict (tuples become lists)."""
        return json.loads(json.dumps(asdict(self), default=list))


def chunk_env_kwargs(config: ImitationConfig, chunk: int = 0) -> dict[str, Any]:
    """The env options of chunk ``chunk`` (``env_kwargs`` and its ``env_mixture`` entry)."""
    mixture = config.env_mixture
    return {**config.env_kwargs, **(mixture[chunk % len(mixture)] if mixture else {})}


def make_env(config: ImitationConfig, chunk: int = 0) -> gym.Env:
    """The env of chunk ``chunk`` of the run, unwrapped (teachers read its world): a
    ``SATGraphEnv``, or a ``TeamJointEnv`` for ``SATGraph-Team-v0``."""
    import sb3_satgraph  # noqa: F401  (registers the ids)

    return gym.make(config.env_id, **chunk_env_kwargs(config, chunk)).unwrapped


def _is_team(env: gym.Env) -> bool:
    from sb3_satgraph.envs.team import TeamJointEnv

    return isinstance(env, TeamJointEnv)


def make_student(config: ImitationConfig, env: gym.Env, **ppo_kwargs: Any):
    """The student before round 0, ready to be fitted and fine-tuned: a fresh PPO model of
    the graph policy, or ``config.initial_model``. On a team env it is built on a
    :class:`~sb3_satgraph.envs.vec_env.TeamVecEnv` (one slot per robot)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_satgraph.envs.vec_env import TeamVecEnv
    from sb3_satgraph.policies import SATGraphPolicy
    from sb3_satgraph.training.buffers import GraphRolloutBuffer

    if config.initial_model is not None:
        if ppo_kwargs:
            raise ValueError(
                "ppo_kwargs cannot be given with initial_model (the model keeps its own)"
            )
        return _initial_student(config, env)
    policy_kwargs = dict(config.policy_kwargs)
    if _is_team(env):
        env = make_vec_env(
            config.env_id,
            n_envs=1,
            seed=config.seed,
            env_kwargs=chunk_env_kwargs(config),
            vec_env_cls=TeamVecEnv,
        )
        if chunk_env_kwargs(config).get("team_aware_channels"):
            # Recorded with the model, so that evaluations build the same channels.
            policy_kwargs["team_aware_channels"] = True
    return PPO(
        SATGraphPolicy,
        env,
        policy_kwargs=policy_kwargs,
        gamma=config.gamma,
        seed=config.seed,
        device="cpu",
        **{"rollout_buffer_class": GraphRolloutBuffer, **ppo_kwargs},
    )


def _initial_student(config: ImitationConfig, env: gym.Env):
    """``config.initial_model`` loaded to be trained (a single-robot model on a team env
    widened to independent play), refused if it reads other channels than the env."""
    from stable_baselines3 import PPO

    from sb3_satgraph.pretrained import model_path
    from sb3_satgraph.safe_load import load_for_training
    from sb3_satgraph.training.team import team_model_from_single

    spec = config.initial_model
    path = Path(spec) if spec.endswith(".zip") else model_path(spec)
    if not path.is_file():
        raise ValueError(f"initial_model {spec!r}: no such file")
    model = load_for_training(PPO, path, device="cpu")
    extractor = model.policy.features_extractor_kwargs
    channels = tuple(extractor.get("observation_channels", ()))
    wanted = tuple(chunk_env_kwargs(config).get("observation_channels", ()))
    if channels != wanted:
        raise ValueError(
            f"initial_model {spec!r} reads observation_channels {list(channels)}, but the "
            f"env's are {list(wanted)}; set env_kwargs' observation_channels to the model's"
        )
    if _is_team(env) and not extractor.get("team_column"):
        extra = {
            key: value
            for key, value in chunk_env_kwargs(config).items()
            if key not in ("num_robots", "observation_channels")
        }
        model = team_model_from_single(model, env.num_robots, config.seed, extra)
    elif not _is_team(env) and extractor.get("team_column"):
        raise ValueError(f"initial_model {spec!r} is a team model; the env {config.env_id} is not")
    else:
        aware = bool(chunk_env_kwargs(config).get("team_aware_channels", False))
        if _is_team(env) and bool(extractor.get("team_aware_channels", False)) != aware:
            raise ValueError(
                f"initial_model {spec!r} was trained with team_aware_channels="
                f"{not aware}, the env's is {aware}; set env_kwargs' team_aware_channels "
                "to the model's"
            )
    return model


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


def chunk_states(config: ImitationConfig) -> int:
    """Labelled states each chunk of a round collects, at least (whole episodes kept)."""
    return -(-config.steps_per_round // config.n_envs)


def collect_chunk(
    model: Any,
    config: ImitationConfig,
    round_index: int,
    chunk: int,
    env: gym.Env,
    on_step: Callable[[int], None] | None = None,
) -> dict[str, np.ndarray]:
    """Play whole episodes with the teacher/student mixture in one env; label every state.

    Chunk ``chunk`` of round ``round_index`` is a pure function of the config, those two
    numbers and the student's weights: its episode seeds, coin flips and the student's
    samples come from streams of its own, so chunks can be labelled in any order, in any
    process, and a killed round resumes at the first chunk it had not saved.

    Returns
    -------
    dict of numpy.ndarray
        The state arrays of :data:`_STATE_KEYS` and the graph arrays of
        :data:`_GRAPH_KEYS` (one row per episode; ``graph`` indexes them).
    """
    beta = config.beta_decay**round_index
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, round_index, 0, chunk]))
    episode_seeds = _episode_seeds(config, round_index, chunk)
    teacher = _teacher(config, env)
    states: dict[str, list] = {key: [] for key in _STATE_KEYS}
    graphs: dict[str, list] = {key: [] for key in _GRAPH_KEYS}
    target = chunk_states(config)
    threads = th.get_num_threads()
    # One thread and a generator of the chunk's own: the student's samples are the same
    # in every process, whatever else ran before.
    with th.random.fork_rng(devices=[]):
        th.manual_seed(int(rng.integers(2**31)))
        th.set_num_threads(1)
        try:
            while len(states["action"]) < target:
                seed = next(episode_seeds)
                if _is_team(env):
                    _label_team_episode(
                        env, teacher, model, seed, rng, beta, config.gamma, states, graphs, on_step
                    )
                    continue
                obs, info = env.reset(seed=seed)
                teacher.reset(env, seed)
                graph = len(graphs["node_mask"])
                for key in _GRAPH_KEYS:
                    graphs[key].append(obs[key])
                rewards: list[float] = []
                done = False
                while not done:
                    label = int(teacher.act(obs, info))
                    move = label
                    if rng.random() >= beta:
                        move = int(model.policy.predict_graph(obs, deterministic=False))
                    for key in ("x", "neighbors", "action_mask"):
                        states[key].append(obs[key])
                    states["robot"].append(obs["robot"])
                    states["graph"].append(graph)
                    states["action"].append(label)
                    obs, reward, terminated, truncated, info = env.step(move)
                    rewards.append(float(reward))
                    done = terminated or truncated
                    if on_step is not None:
                        on_step(1)
                states["return"].extend(_discounted(rewards, config.gamma))
        finally:
            th.set_num_threads(threads)
    return _chunk_data(states, graphs)


def _label_team_episode(
    env: gym.Env,
    teacher: Any,
    model: Any,
    seed: int,
    rng: np.random.Generator,
    beta: float,
    gamma: float,
    states: dict[str, list],
    graphs: dict[str, list],
    on_step: Callable[[int], None] | None,
) -> None:
    """One team episode of :func:`collect_chunk`: every robot's state labelled with the
    move the teacher plans for it (in robot order, as the harness plays a team).

    The coin flip is per step: the teacher moves the whole team with probability
    ``beta``, else every robot samples from the student. Each robot's states go in as
    its own, with the team's discounted return.
    """
    team = env.team
    observations, infos = team.reset(seed=seed)
    teacher.reset(team, seed)
    agents = team.possible_agents
    graph = len(graphs["node_mask"])
    for key in _GRAPH_KEYS:
        graphs[key].append(observations[agents[0]][key])
    robots: list[dict[str, list]] = [
        {key: [] for key in ("x", "neighbors", "action_mask", "robot", "action")} for _ in agents
    ]
    rewards: list[float] = []
    done = False
    while not done:
        per_robot = [observations[agent] for agent in agents]
        labels = np.asarray(teacher.act_team(per_robot, [infos[agent] for agent in agents]))
        moves = labels
        if rng.random() >= beta:
            moves = np.asarray(model.policy.predict_graph(_stack(per_robot), deterministic=False))
        for record, obs, label in zip(robots, per_robot, labels.tolist(), strict=True):
            for key in ("x", "neighbors", "action_mask", "robot"):
                record[key].append(obs[key])
            record["action"].append(int(label))
        observations, team_rewards, terminations, truncations, infos = team.step(
            dict(zip(agents, moves.tolist(), strict=True))
        )
        rewards.append(float(team_rewards[agents[0]]))
        done = terminations[agents[0]] or truncations[agents[0]]
        if on_step is not None:
            on_step(len(agents))
    returns = _discounted(rewards, gamma)
    for record in robots:
        for key, values in record.items():
            states[key].extend(values)
        states["graph"].extend([graph] * len(rewards))
        states["return"].extend(returns)


def _episode_seeds(config: ImitationConfig, round_index: int, chunk: int) -> Iterator[int]:
    """The seeds of chunk ``chunk``'s episodes, in order (:func:`collect_chunk`'s)."""
    sequence = np.random.SeedSequence([config.seed, round_index, 1, chunk])
    while True:
        yield int(sequence.spawn(1)[0].generate_state(1)[0])


def can_label_batched(config: ImitationConfig) -> bool:
    """Whether a round can be labelled on the batched world (:func:`collect_chunks_batched`):
    the ``greedy`` teacher on a single-robot SATGraph id."""
    from sb3_satgraph.envs import is_batchable_env_id

    return config.expert == "greedy" and is_batchable_env_id(config.env_id)


def collect_chunks_batched(
    model: Any,
    config: ImitationConfig,
    round_index: int,
    chunks: list[int],
    on_step: Callable[[int], None] | None = None,
    on_chunk: Callable[[int, dict[str, np.ndarray]], None] | None = None,
) -> dict[int, dict[str, np.ndarray]]:
    """:func:`collect_chunk` of several chunks at once, one slot of a batched world each.

    The chunks play in lockstep (:class:`~sb3_satgraph.world.batch.BatchedWorld`, the
    observation of every slot built at once), the greedy teacher labels every slot with
    one :func:`~sb3_satgraph.baselines.greedy.batched_greedy_moves`, and the students'
    moves of a step come from one forward pass. Each chunk keeps its own streams (episode
    seeds, coin flips, the teacher's ties, and a torch generator seeded as
    :func:`collect_chunk` seeds the global one, sampling as ``predict_graph`` samples), so
    a chunk's data is the data :func:`collect_chunk` labels.

    Returns
    -------
    dict
        Chunk index to its data. ``on_chunk(chunk, data)`` is called as each finishes.
    """
    import gymnasium.utils.seeding as seeding

    from sb3_satgraph.baselines.greedy import batched_greedy_moves
    from sb3_satgraph.envs.observation import BatchObservationBuilder
    from sb3_satgraph.world.batch import BatchedWorld

    env = make_env(config)
    cfg = env.config
    beta = config.beta_decay**round_index
    slots = len(chunks)
    world = BatchedWorld(cfg, slots)
    builder = BatchObservationBuilder(
        env.max_nodes, env.max_edges, cfg.position_scale, env.observation_channels
    )
    coins = [
        np.random.default_rng(np.random.SeedSequence([config.seed, round_index, 0, c]))
        for c in chunks
    ]
    samplers = []
    for rng in coins:
        generator = th.Generator()
        generator.manual_seed(int(rng.integers(2**31)))
        samplers.append(generator)
    seeds = [_episode_seeds(config, round_index, c) for c in chunks]
    target = chunk_states(config)
    states = [{key: [] for key in _STATE_KEYS} for _ in chunks]
    graphs = [{key: [] for key in _GRAPH_KEYS} for _ in chunks]
    rewards: list[list[float]] = [[] for _ in chunks]
    teachers: list[np.random.Generator] = [None] * slots  # type: ignore[list-item]
    active = np.ones(slots, dtype=bool)
    results: dict[int, dict[str, np.ndarray]] = {}

    def start(batch_slots: list[int]) -> None:
        episode = [next(seeds[b]) for b in batch_slots]
        # SATGraphEnv.reset(seed=s): its generator from s, the world's seed drawn from it.
        world.reset(
            [int(seeding.np_random(s)[0].integers(2**63 - 1)) for s in episode], batch_slots
        )
        for b, seed in zip(batch_slots, episode, strict=True):
            # Agent.reset: the teacher's ties from a stream of the episode seed.
            teachers[b] = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])

    start(list(range(slots)))
    builder.attach(world)
    observation = builder.build(world)
    for b in range(slots):
        for key in _GRAPH_KEYS:
            graphs[b][key].append(observation[key][b])
    policy = model.policy
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        while active.any():
            labels = batched_greedy_moves(world, teachers, cfg.w_search, cfg.w_track)
            moves = labels.copy()
            student = [b for b in np.flatnonzero(active).tolist() if coins[b].random() >= beta]
            if student:
                tensors = {key: th.as_tensor(observation[key][student]) for key in OBSERVATION_KEYS}
                policy.set_training_mode(False)
                with th.inference_mode():
                    probs = policy.get_distribution(tensors).distribution.probs
                for row, b in enumerate(student):
                    draw = th.multinomial(probs[row : row + 1], 1, True, generator=samplers[b])
                    moves[b] = int(draw)
            for b in np.flatnonzero(active).tolist():
                record = states[b]
                for key in ("x", "neighbors", "action_mask"):
                    record[key].append(observation[key][b])
                record["robot"].append(observation["robot"][b])
                record["graph"].append(len(graphs[b]["node_mask"]) - 1)
                record["action"].append(int(labels[b]))
            result = world.step(moves)
            if on_step is not None:
                on_step(int(active.sum()))
            ended = []
            for b in np.flatnonzero(active).tolist():
                rewards[b].append(float(result.rewards[b]))
                if result.terminated[b] or result.truncated[b]:
                    states[b]["return"].extend(_discounted(rewards[b], config.gamma))
                    rewards[b] = []
                    if len(states[b]["action"]) >= target:
                        active[b] = False
                        results[chunks[b]] = data = _chunk_data(states[b], graphs[b])
                        if on_chunk is not None:
                            on_chunk(chunks[b], data)
                    else:
                        ended.append(b)
            if ended:
                start(ended)
                builder.attach(world)
            observation = builder.build(world)
            for b in ended:
                for key in _GRAPH_KEYS:
                    graphs[b][key].append(observation[key][b])
    finally:
        th.set_num_threads(threads)
    return results


def _chunk_data(states: dict[str, list], graphs: dict[str, list]) -> dict[str, np.ndarray]:
    """A chunk's lists as the arrays of a dataset (:func:`collect_chunk`'s layout)."""
    data = {key: np.asarray(states[key]) for key in _STATE_KEYS}
    data["x"] = data["x"].astype(np.float32)
    data["robot"] = data["robot"].reshape(-1, 1).astype(np.float32)
    data["action"] = data["action"].astype(np.int64)
    data["return"] = data["return"].astype(np.float32)
    data["graph"] = data["graph"].astype(np.int64)
    for key in _GRAPH_KEYS:
        data[key] = np.stack(graphs[key])
    return data


def _collect_chunk_in_worker(
    config_json: dict[str, Any], round_index: int, chunk: int, weights: dict[str, th.Tensor]
) -> dict[str, np.ndarray]:
    """:func:`collect_chunk` in a worker process, on a student rebuilt from ``weights``."""
    config = ImitationConfig(**config_json)
    env = make_env(config, chunk)
    model = make_student(config, env)
    model.policy.load_state_dict(weights)
    return collect_chunk(model, config, round_index, chunk, env)


def collect_round(
    model: Any,
    config: ImitationConfig,
    round_index: int,
    envs: list[gym.Env],
    on_step: Callable[[int], None] | None = None,
    workers: int = 1,
    chunk_dir: Path | None = None,
    batched: bool = False,
) -> dict[str, np.ndarray]:
    """Label one round: ``config.n_envs`` chunks (:func:`collect_chunk`), merged in order.

    Parameters
    ----------
    model : PPO
        The student entering the round.
    config : ImitationConfig
        The run.
    round_index : int
        The round (its teacher share is ``beta_decay ** round_index``).
    envs : list of gym.Env
        Envs for chunks labelled in this process (chunk i uses ``envs[i % len(envs)]``).
    on_step : callable, optional
        Called with the number of states labelled (progress).
    workers : int
        Processes labelling chunks side by side (1: this process); the labels are the
        same for any number.
    chunk_dir : Path, optional
        Where each finished chunk is saved (``chunk-<i>.npz``) and found again on resume.
    batched : bool
        Label the chunks in lockstep on the batched world where the teacher allows it
        (:func:`can_label_batched`, :func:`collect_chunks_batched`: the same labels), in
        this process; otherwise chunk by chunk.

    Returns
    -------
    dict of numpy.ndarray
        The round's dataset (as :func:`merge` of its chunks).
    """
    chunks: list[dict[str, np.ndarray] | None] = [None] * config.n_envs
    paths = [
        None if chunk_dir is None else chunk_dir / f"chunk-{i}.npz" for i in range(config.n_envs)
    ]
    for i, path in enumerate(paths):
        if path is not None and path.is_file():
            chunks[i] = _load_npz(path)
            if chunks[i] is not None and on_step is not None:
                on_step(len(chunks[i]["action"]))
    todo = [i for i, data in enumerate(chunks) if data is None]
    if chunk_dir is not None:
        chunk_dir.mkdir(parents=True, exist_ok=True)

    def finished(i: int, data: dict[str, np.ndarray]) -> None:
        chunks[i] = data
        if paths[i] is not None:
            _save_npz(data, paths[i])

    if batched and todo and can_label_batched(config):
        collect_chunks_batched(model, config, round_index, todo, on_step, finished)
    elif workers <= 1 or len(todo) <= 1:
        for i in todo:
            finished(i, collect_chunk(model, config, round_index, i, envs[i % len(envs)], on_step))
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from multiprocessing import get_context

        from sb3_satgraph.evaluation.runner import init_worker

        weights = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
        with ProcessPoolExecutor(
            max_workers=min(workers, len(todo)),
            mp_context=get_context("spawn"),
            initializer=init_worker,
            initargs=(os.getpid(),),
        ) as pool:
            futures = {
                pool.submit(_collect_chunk_in_worker, config.to_json(), round_index, i, weights): i
                for i in todo
            }
            for future in as_completed(futures):
                data = future.result()
                finished(futures[future], data)
                if on_step is not None:
                    on_step(len(data["action"]))
    return merge([data for data in chunks if data is not None])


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
        # A config written before an option existed had that option's default.
        defaults = ImitationConfig(env_id=config.env_id, expert=config.expert).to_json()
        saved = {**defaults, **saved}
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


def _check_envs(config: ImitationConfig, envs: list[gym.Env]) -> None:
    """The chunks' envs must give observations of one layout (one dataset holds them)."""

    def layout(env: gym.Env) -> dict[str, tuple[int, ...]]:
        space = env.robot_observation_space if _is_team(env) else env.observation_space
        return {key: box.shape for key, box in space.spaces.items()}

    first = layout(envs[0])
    for i, env in enumerate(envs[1:], start=1):
        if layout(env) != first:
            raise ValueError(
                f"env_mixture: chunk {i}'s env ({chunk_env_kwargs(config, i)}) has "
                f"observation shapes {layout(env)}, chunk 0's {first}; the set-ups of one "
                "run must share max_nodes, max_edges and the observation channels"
            )


def imitate(
    config: ImitationConfig,
    work_dir: str | Path,
    progress: bool = True,
    ppo_kwargs: dict[str, Any] | None = None,
    workers: int = 1,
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
    workers : int
        Processes labelling a round's chunks side by side (the labels do not depend on
        it); worth it for a slow teacher such as ``rollout``.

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
    envs = [make_env(config, i) for i in range(config.n_envs)]
    _check_envs(config, envs)
    done_rounds = [k for k in range(config.rounds) if (work_dir / f"student-{k}.zip").is_file()]
    first = max(done_rounds) + 1 if done_rounds else 0
    if first:
        # Its own students, loaded without unpickling (docs/security.md).
        from sb3_satgraph.safe_load import load_for_training

        model = load_for_training(PPO, work_dir / f"student-{first - 1}.zip", device="cpu")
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
            chunk_dir = work_dir / f"round-{k}.chunks"
            data = collect_round(
                model,
                config,
                k,
                envs,
                bar.update,
                workers=workers,
                chunk_dir=chunk_dir,
                batched=True,
            )
            _save_npz(data, path)
            shutil.rmtree(chunk_dir, ignore_errors=True)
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
