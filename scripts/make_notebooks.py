"""Write the analysis notebooks (outputs stripped). Re-run after editing this file."""

from __future__ import annotations

from pathlib import Path

import nbformat as nbf

ROOT = Path(__file__).resolve().parents[1]

SETUP = """\
# Quick mode (SATGRAPH_QUICK=1, used by `make test`): 2 short episodes per agent.
# Full mode reloads results/<scenario>/ written by `make results` (or runs it).
from sb3_satgraph.evaluation.experiments import run_experiment, show"""


def experiment_notebook(title: str, intro: str, scenarios: list[tuple[str, str]]):
    cells = [nbf.v4.new_markdown_cell(f"# {title}\n\n{intro}"), nbf.v4.new_code_cell(SETUP)]
    for scenario, text in scenarios:
        cells.append(nbf.v4.new_markdown_cell(text))
        cells.append(nbf.v4.new_code_cell(f'result = run_experiment("{scenario}")\nshow(result)'))
    return cells


NOTEBOOKS = {
    "02_pure_search.ipynb": experiment_notebook(
        "Pure search (thesis Figs. 5.3-5.5)",
        "Entropy decrease rate over time on empty and cluttered maps of three sizes.",
        [
            ("search-15", "## 15x15, the training size (Fig. 5.3)"),
            ("search-11", "## 11x11, small scale (Fig. 5.4)"),
            ("search-21", "## 21x21, large scale (Fig. 5.5)"),
        ],
    ),
    "03_pure_tracking.ipynb": experiment_notebook(
        "Pure tracking (thesis Figs. 5.6-5.8)",
        "Targets known at reset; J-bar against the targets' spread and their number.",
        [
            ("track-2", "## Two targets: J-bar vs their mean distance (Fig. 5.6)"),
            ("track-n", "## 1 to 20 targets (Figs. 5.7, 5.8)"),
        ],
    ),
    "04_search_and_track.ipynb": experiment_notebook(
        "Search and track (thesis Figs. 5.9-5.18, Table 5.1)",
        "Unknown targets: J-bar vs their number, discoveries over time, tracking at the end.",
        [
            ("sat-11", "## 11x11 (Figs. 5.9-5.13)"),
            ("sat-15", "## 15x15 (Figs. 5.14-5.16)"),
            ("sat-21", "## 21x21 with 20 targets (Figs. 5.17, 5.18, Table 5.1)"),
        ],
    ),
    "05_tradeoff.ipynb": experiment_notebook(
        "The search / track trade-off (thesis Figs. 5.19, 5.20, Table 5.2)",
        "NBV, its search-prioritised variant and the learned policy, 15x15 with 20 targets.",
        [("tradeoff", "## 15x15, 20 targets")],
    ),
}

TEAM = [
    nbf.v4.new_markdown_cell(
        "# A team of robots (MODEL.md 11)\n\n"
        "R robots share one search map and one set of beliefs (information is shared) and "
        "each chooses its own move from its own view (decisions are not). The env is a "
        "PettingZoo `ParallelEnv`; the harness runs team planners (each robot plans in robot "
        "order, knowing the plans before it), independent play of a single-robot model and "
        "the learned team policy, which starts as independent play and is fine-tuned by PPO "
        "on the team."
    ),
    nbf.v4.new_code_cell("""\
import matplotlib.pyplot as plt
import numpy as np
from sb3_satgraph.envs import SATGraphTeamEnv

env = SATGraphTeamEnv(num_robots=3, grid_size=15, num_targets=6, render_mode="rgb_array")
observations, infos = env.reset(seed=0)
rng = np.random.default_rng(0)
for _ in range(20):
    actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"])))
               for a, o in observations.items()}
    observations, rewards, terminations, truncations, infos = env.step(actions)
print(infos["robot_0"]["robots"], rewards)
plt.imshow(env.render()); plt.axis("off");"""),
    nbf.v4.new_markdown_cell(
        "## 21x21 maps, 20 targets, 1, 2 or 4 robots (`team-21`)\n\n"
        "J-bar, the entropy removed at fixed steps and the time until every target has been "
        "discovered, against the team size."
    ),
    nbf.v4.new_code_cell(SETUP),
    nbf.v4.new_code_cell('result = run_experiment("team-21")\nshow(result)'),
]

ANY_GRAPH = [
    nbf.v4.new_markdown_cell(
        "# Any map, any graph, other target motion (MODEL.md 12 and 13)\n\n"
        "The thesis works on square lattices with random-walk targets. Here: a ROS "
        "`map_server` map of a building, a probabilistic roadmap (PRM) of a cluttered map "
        "and a waypoint graph from networkx, with the shipped lattice policy acting on "
        "each (it scores whatever neighbours it is given), then targets that flee."
    ),
    nbf.v4.new_code_cell("""\
import os
import matplotlib.pyplot as plt
import networkx as nx
import numpy as np
import sb3_satgraph
from sb3_satgraph.world.ros_map import BUILDING_MAP

QUICK = os.environ.get("SATGRAPH_QUICK", "") not in ("", "0")
model = sb3_satgraph.load_pretrained("sat")

waypoints = nx.random_geometric_graph(120, 0.16, seed=3)
for _, data in waypoints.nodes(data=True):
    data["pos"] = tuple(80.0 * np.asarray(data["pos"]))  # metres

graphs = {
    "ROS map of a building": dict(obstacles=str(BUILDING_MAP), resolution=1.5,
                                  sensor_range=2.2, position_scale=21.0),
    "PRM of a cluttered map": dict(graph="prm"),
    "networkx waypoint graph": dict(graph=waypoints),
}

def play(options, steps):
    env = sb3_satgraph.make_pretrained_env("sat", render_mode="rgb_array", **options)
    obs, info = env.reset(seed=0)
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(model.policy.predict_graph(obs))
        if terminated or truncated:
            break
    return env, info

fig, axes = plt.subplots(1, 3, figsize=(15, 5))
for ax, (title, options) in zip(axes, graphs.items()):
    env, info = play(options, 20 if QUICK else 150)
    ax.imshow(env.render()); ax.axis("off")
    ax.set_title(f"{title}: {env.action_space.n} move slots, "
                 f"{info['n_discovered']} of {info['num_targets']} found")"""),
    nbf.v4.new_markdown_cell(
        "## The paired verdicts\n\n"
        "`heldout-sat-prm`: the PRM model (trained on PRMs, 12 move slots) and the lattice "
        "model zero-shot against the planners that plan on any graph; `ros-building`: the "
        "building map; `motion-15`: each agent's loss when the targets move otherwise than "
        "its beliefs assume."
    ),
    nbf.v4.new_code_cell(SETUP),
    nbf.v4.new_code_cell('result = run_experiment("heldout-sat-prm")\nshow(result)'),
    nbf.v4.new_code_cell('result = run_experiment("ros-building")\nshow(result)'),
    nbf.v4.new_code_cell('result = run_experiment("motion-15")\nshow(result)'),
]

TOUR = [
    nbf.v4.new_markdown_cell(
        "# A tour: the environment, its graph observation, the policy and a training run"
    ),
    nbf.v4.new_code_cell("""\
import os
import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np
import torch as th
import sb3_satgraph  # registers the SATGraph-* envs

QUICK = os.environ.get("SATGRAPH_QUICK", "") not in ("", "0")
env = gym.make("SATGraph-SAT-v0", render_mode="rgb_array")
obs, info = env.reset(seed=0)
print(info)
plt.imshow(env.render()); plt.axis("off");"""),
    nbf.v4.new_markdown_cell(
        "The observation is a padded graph: node features "
        "`[is_robot, H, xi, is_abstract, dx, dy]`, masks, the edge index, the robot and its "
        "neighbours."
    ),
    nbf.v4.new_code_cell("""\
for key, value in obs.items():
    print(f"{key:12s} {value.shape} {value.dtype}")
n = int(obs["node_mask"].sum()) - 1
print(f"{n} place nodes, {int(obs['edge_mask'].sum())} directed edges")"""),
    nbf.v4.new_markdown_cell(
        "The policy decodes a batch of observations into one PyG `HeteroData` graph."
    ),
    nbf.v4.new_code_cell("""\
from sb3_satgraph.policies import decode_observation
batch = {k: th.as_tensor(v[None]) for k, v in obs.items()}
print(decode_observation(batch))"""),
    nbf.v4.new_markdown_cell(
        "A short PPO run with the graph policy, then a comparison on fresh seeds."
    ),
    nbf.v4.new_code_cell("""\
from stable_baselines3 import PPO
from sb3_satgraph.policies import SATGraphPolicy
from sb3_satgraph.training.buffers import GraphRolloutBuffer  # decodes each rollout once

train_env = gym.make("SATGraph-SAT-v0", grid_size=9, max_steps=100, reward_scale=0.1)
model = PPO(SATGraphPolicy, train_env, n_steps=256, batch_size=64, n_epochs=4, seed=0,
            rollout_buffer_class=GraphRolloutBuffer,
            policy_kwargs=dict(gnn="hetero", hidden_dim=32), verbose=0)
model.learn(512 if QUICK else 20_000, progress_bar=not QUICK)"""),
    nbf.v4.new_code_cell("""\
from sb3_satgraph.baselines import RandomAgent
from sb3_satgraph.evaluation import run_episode
from sb3_satgraph.evaluation.agents import LearnedAgent

eval_env = sb3_satgraph.SATGraphEnv(grid_size=9, max_steps=100)
for agent in (RandomAgent(), LearnedAgent(model, "ppo")):
    results = [run_episode(eval_env, agent, seed=1000 + i) for i in range(2 if QUICK else 20)]
    print(f"{agent.name:8s} J-bar {np.mean([r.jbar for r in results]):.3f}  "
          f"return {np.mean([r.reward.sum() for r in results]):.1f}")"""),
]


def main() -> None:
    (ROOT / "notebooks").mkdir(exist_ok=True)
    metadata = {"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}}
    notebooks = {
        "01_tour.ipynb": TOUR,
        **NOTEBOOKS,
        "06_team.ipynb": TEAM,
        "07_any_graph.ipynb": ANY_GRAPH,
    }
    for name, cells in notebooks.items():
        nb = nbf.v4.new_notebook(cells=cells, metadata=metadata)
        nbf.write(nb, ROOT / "notebooks" / name)
        print("wrote", name)


if __name__ == "__main__":
    main()
