"""Imitation on the team env: per-robot labels of the team plan, a warm start, set-up mixtures."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

import sb3_satgraph.training.imitation as imitation
from sb3_satgraph.cli import imitate as imitate_cli
from sb3_satgraph.evaluation.agents import make_agent
from sb3_satgraph.training.imitation import (
    ImitationConfig,
    collect_chunk,
    collect_round,
    imitate,
    make_env,
    make_student,
    read_log,
)
from sb3_satgraph.training.team import TEAM_COLUMN

CHANNELS = ["belief_mass", "view_gain", "reach_gain"]
POLICY = dict(hidden_dim=16, abstract_input="pooled", observation_channels=CHANNELS)
ENV = dict(grid_size=7, max_steps=30, num_targets=2, observation_channels=CHANNELS)


def _team_config(**changes) -> ImitationConfig:
    """A tiny team run: 7x7 maps, 2 robots unless the mixture says otherwise."""
    base = dict(
        env_id="SATGraph-Team-v0",
        expert="greedy",
        rounds=1,
        steps_per_round=120,
        n_envs=2,
        epochs=1,
        batch_size=64,
        seed=3,
        env_kwargs={**ENV, "num_robots": 2},
        policy_kwargs={**POLICY, "team_column": True},
    )
    return ImitationConfig(**{**base, **changes})


@pytest.fixture(scope="module")
def single_model(tmp_path_factory):
    """A small single-robot student saved as a .zip (the warm start's source)."""
    config = ImitationConfig(
        env_id="SATGraph-SAT-v0",
        expert="greedy",
        env_kwargs=ENV,
        policy_kwargs=POLICY,
        seed=5,
    )
    model = make_student(config, make_env(config))
    # Weights away from the initialisation, so independent play is not a near-uniform one.
    with th.no_grad():
        for parameter in model.policy.parameters():
            parameter.add_(0.3 * th.randn_like(parameter))
    path = tmp_path_factory.mktemp("single") / "single.zip"
    model.save(path)
    return model, path


def _replay_teacher(config: ImitationConfig, chunk: int, seed: int):
    """The harness's way of playing a team: the greedy agent's act_team on the team env."""
    team = make_env(config, chunk).team
    observations, infos = team.reset(seed=seed)
    agent = make_agent("greedy")
    agent.reset(team, seed)
    moves, views = [], []
    done = False
    while not done:
        per_robot = [observations[a] for a in team.possible_agents]
        action = agent.act_team(per_robot, [infos[a] for a in team.possible_agents])
        moves.append(action)
        views.append([obs["x"] for obs in per_robot])
        observations, _, terminations, truncations, infos = team.step(
            dict(zip(team.possible_agents, action.tolist(), strict=True))
        )
        done = terminations["robot_0"] or truncations["robot_0"]
    return np.array(moves), np.array(views)


def test_behaviour_cloning_labels_each_robot_with_the_team_plan():
    config = _team_config(env_mixture=[{"num_robots": 2}, {"num_robots": 3}])
    for chunk, robots in ((0, 2), (1, 3)):
        env = make_env(config, chunk)
        model = make_student(config, env)
        data = collect_chunk(model, config, 0, chunk, env)  # round 0: the teacher drives
        seed = next(imitation._episode_seeds(config, 0, chunk))
        moves, views = _replay_teacher(config, chunk, seed)
        steps = len(moves)
        assert steps == config.env_kwargs["max_steps"]
        # Robot i's states of the first episode are rows i*T .. (i+1)*T - 1.
        assert len(data["action"]) % (robots * steps) == 0
        for i in range(robots):
            rows = slice(i * steps, (i + 1) * steps)
            np.testing.assert_array_equal(data["action"][rows], moves[:, i])
            np.testing.assert_array_equal(data["x"][rows], views[:, i])
            # Every robot carries the team's return, and the first episode's graph.
            np.testing.assert_array_equal(data["return"][rows], data["return"][:steps])
        assert (data["graph"][: robots * steps] == 0).all()
        # The robots' views differ (their own position, the others in the team column).
        assert not np.array_equal(views[:, 0], views[:, 1])


def test_dagger_mixes_the_students_moves_into_a_team_round():
    config = _team_config(beta_decay=0.0)  # round 1: the student moves every robot
    env = make_env(config)
    model = make_student(config, env)
    data = collect_chunk(model, config, 1, 0, env)
    seed = next(imitation._episode_seeds(config, 1, 0))
    teacher_moves, teacher_views = _replay_teacher(config, 0, seed)
    steps = len(teacher_moves)
    # The student's (random, untrained) moves lead elsewhere than the teacher's episode.
    assert not np.array_equal(data["x"][:steps], teacher_views[:, 0])
    assert data["action_mask"][np.arange(len(data["action"])), data["action"]].all()


def test_a_single_robot_initial_model_starts_as_independent_play(single_model):
    single, path = single_model
    config = _team_config(initial_model=str(path))
    env = make_env(config)
    student = make_student(config, env)
    assert student.policy.features_extractor_kwargs["team_column"] is True
    observations, _ = env.reset(seed=11)
    x = observations["x"]  # (R, max_nodes, columns) with the team column
    team = {key: th.as_tensor(np.asarray(v, dtype=np.float32)) for key, v in observations.items()}
    alone = dict(team)
    alone["x"] = th.as_tensor(np.delete(x, TEAM_COLUMN, axis=2).astype(np.float32))
    with th.no_grad():
        team_probs = student.policy.get_distribution(team).distribution.probs
        single_probs = single.policy.get_distribution(alone).distribution.probs
    th.testing.assert_close(team_probs, single_probs)
    assert (team_probs.max(dim=1).values > 0.3).any()  # not a uniform policy


def test_a_team_run_resumes_and_continues(single_model, tmp_path):
    _, path = single_model
    config = _team_config(
        initial_model=str(path), env_mixture=[{"num_robots": 2}, {"num_robots": 3}]
    )
    first = imitate(config, tmp_path / "run", progress=False)
    more = ImitationConfig(**{**config.to_json(), "rounds": 2})
    second = imitate(more, tmp_path / "run", progress=False)
    log = read_log(tmp_path / "run")
    assert [entry["round"] for entry in log] == [0, 1]
    assert log[1]["dataset"] > log[0]["dataset"]
    assert first.policy.features_extractor_kwargs["team_column"]
    assert second.policy.features_extractor_kwargs["team_column"]


def test_parallel_team_labelling_equals_sequential(single_model):
    _, path = single_model
    config = _team_config(initial_model=str(path), n_envs=2, steps_per_round=60)
    envs = [make_env(config, i) for i in range(config.n_envs)]
    model = make_student(config, envs[0])
    sequential = collect_round(model, config, 1, envs)
    parallel = collect_round(model, config, 1, envs, workers=2)
    assert sequential.keys() == parallel.keys()
    for key in sequential:
        np.testing.assert_array_equal(sequential[key], parallel[key], err_msg=key)


def test_a_mixture_of_other_paddings_is_refused(tmp_path):
    config = _team_config(env_mixture=[{}, {"grid_size": 9}])
    with pytest.raises(ValueError, match="env_mixture: chunk 1"):
        imitate(config, tmp_path / "run", progress=False)


@pytest.mark.parametrize(
    "changes, named",
    [
        (dict(env_mixture="num_robots=4"), "env_mixture"),
        (dict(env_mixture=[{"num_robots": 2}, 4]), "env_mixture"),
        (dict(initial_model=""), "initial_model"),
        (dict(initial_model=3), "initial_model"),
    ],
)
def test_bad_team_options_raise(changes, named):
    with pytest.raises(ValueError, match=named):
        _team_config(**changes)


def test_an_initial_model_that_reads_other_channels_is_refused(single_model):
    _, path = single_model
    config = _team_config(
        initial_model=str(path),
        env_kwargs={**ENV, "num_robots": 2, "observation_channels": []},
        policy_kwargs={**POLICY, "observation_channels": [], "team_column": True},
    )
    with pytest.raises(ValueError, match="observation_channels"):
        make_student(config, make_env(config))


def test_a_team_initial_model_on_a_single_robot_env_is_refused(single_model, tmp_path):
    _, path = single_model
    config = _team_config(initial_model=str(path))
    team_path = tmp_path / "team.zip"
    make_student(config, make_env(config)).save(team_path)
    single_env = ImitationConfig(
        env_id="SATGraph-SAT-v0",
        expert="greedy",
        env_kwargs=ENV,
        policy_kwargs=POLICY,
        initial_model=str(team_path),
    )
    with pytest.raises(ValueError, match="is a team model"):
        make_student(single_env, make_env(single_env))


def test_cli_rejects_a_mixture_that_is_not_json(tmp_path, capsys):
    argv = ["--env", "SATGraph-Team-v0", "--env-mixture", "{num_robots: 4", "--no-progress"]
    with pytest.raises(SystemExit) as raised:
        imitate_cli.main([*argv, "--out", str(tmp_path / "m.zip")])
    assert raised.value.code == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("satgraph-imitate: error: --env-mixture is not JSON"), error


def test_a_team_aware_student_records_its_channels_for_the_harness(single_model, tmp_path):
    from sb3_satgraph.evaluation.recorder import make_env as make_eval_env
    from sb3_satgraph.pretrained_env import pretrained_env_kwargs

    _, path = single_model
    aware_env = {**ENV, "num_robots": 2, "team_aware_channels": True}
    for initial in (str(path), None):
        config = _team_config(initial_model=initial, env_kwargs=aware_env)
        student = make_student(config, make_env(config))
        assert student.policy.features_extractor.team_aware_channels is True
    saved = tmp_path / "aware.zip"
    student.save(saved)
    agent = make_agent(str(saved))
    assert agent.env_options["team_aware_channels"] is True
    _, kwargs = pretrained_env_kwargs(saved)
    assert kwargs["team_aware_channels"] is True
    # The harness's env: the option in a team, dropped for one robot (nothing to count).
    team_env = make_eval_env({**ENV, **agent.env_options, "num_robots": 2})
    reference = make_eval_env(aware_env)
    for robot, obs in team_env.reset(seed=5)[0].items():
        np.testing.assert_array_equal(obs["x"], reference.reset(seed=5)[0][robot]["x"])
    assert type(make_eval_env({**ENV, **agent.env_options})).__name__ == "SATGraphEnv"
    # A team-aware model is refused as the start of a run whose env is not, and back.
    plain = _team_config(initial_model=str(saved))
    with pytest.raises(ValueError, match="team_aware_channels"):
        make_student(plain, make_env(plain))
    plain_team = tmp_path / "plain.zip"
    make_student(_team_config(initial_model=str(path)), make_env(_team_config())).save(plain_team)
    aware = _team_config(initial_model=str(plain_team), env_kwargs=aware_env)
    with pytest.raises(ValueError, match="team_aware_channels"):
        make_student(aware, make_env(aware))


def test_team_aware_channels_need_a_team_model():
    from sb3_satgraph.envs.team import SATGraphTeamEnv
    from sb3_satgraph.policies.policy import SATGraphExtractor

    space = SATGraphTeamEnv(**ENV, num_robots=2).observation_space("robot_0")
    with pytest.raises(ValueError, match="needs team_column=True"):
        SATGraphExtractor(space, observation_channels=CHANNELS, team_aware_channels=True)
    with pytest.raises(ValueError, match="team_aware_channels must be True or False"):
        SATGraphExtractor(
            space, observation_channels=CHANNELS, team_column=True, team_aware_channels=1
        )
