# rl-zoo3 hyperparameters for sb3_contrib.MaskablePPO on the SATGraph envs (satgraph-train --algo ppo_mask).
# `policy: SATGraphPolicy` is resolved by sb3_satgraph.training.register_with_zoo.
# env_kwargs: reward_scale 0.1 keeps returns near unit scale for the critic; it is a
# training option only (evaluation uses the env's default, 1).

SATGraph-v0:
  # Every env option at its default (task 'sat', 1 to 6 targets).
  # Thesis Table 4.1, read as RLlib's PPO settings: 8000 samples per rollout over all envs
  # (8 envs x 1000 steps), minibatch 128, 30 epochs. SB3 differs from RLlib in two ways:
  # target_kl stops the epochs early once the KL exceeds 1.5 x target_kl (RLlib instead
  # adapts a KL penalty, which SB3 does not have), and vf_clip (0.2 in the table) maps to
  # no value clipping, SB3's default, as RLlib's vf_clip_param clips the value loss scale.
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64)"
  n_envs: 8
  n_timesteps: !!float 3e6
  n_steps: 1000
  batch_size: 128
  n_epochs: 30
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 2e-4
  vf_coef: 0.5
  clip_range: 0.2
  ent_coef: 0.01
  target_kl: 0.01
  # Episode statistics of `info` in the monitor CSV and in TensorBoard.
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.MaskableGraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1

SATGraph-Search-v0:
  # Thesis 4.2.2: pure search, sparse or dense search map drawn per episode.
  # Thesis Table 4.1, read as RLlib's PPO settings: 8000 samples per rollout over all envs
  # (8 envs x 1000 steps), minibatch 128, 30 epochs. SB3 differs from RLlib in two ways:
  # target_kl stops the epochs early once the KL exceeds 1.5 x target_kl (RLlib instead
  # adapts a KL penalty, which SB3 does not have), and vf_clip (0.2 in the table) maps to
  # no value clipping, SB3's default, as RLlib's vf_clip_param clips the value loss scale.
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64)"
  n_envs: 8
  n_timesteps: !!float 3e6
  n_steps: 1000
  batch_size: 128
  n_epochs: 30
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 2e-4
  vf_coef: 0.5
  clip_range: 0.2
  ent_coef: 0.01
  target_kl: 0.01
  # Episode statistics of `info` in the monitor CSV and in TensorBoard.
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.MaskableGraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1

SATGraph-Track-v0:
  # Thesis 4.2.2: 1 to 6 targets known at reset, 250 steps.
  # Thesis Table 4.1, read as RLlib's PPO settings: 8000 samples per rollout over all envs
  # (8 envs x 1000 steps), minibatch 128, 30 epochs. SB3 differs from RLlib in two ways:
  # target_kl stops the epochs early once the KL exceeds 1.5 x target_kl (RLlib instead
  # adapts a KL penalty, which SB3 does not have), and vf_clip (0.2 in the table) maps to
  # no value clipping, SB3's default, as RLlib's vf_clip_param clips the value loss scale.
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64)"
  n_envs: 8
  n_timesteps: !!float 3e6
  n_steps: 1000
  batch_size: 128
  n_epochs: 30
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 2e-4
  vf_coef: 0.5
  clip_range: 0.2
  ent_coef: 0.01
  target_kl: 0.01
  # Episode statistics of `info` in the monitor CSV and in TensorBoard.
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.MaskableGraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1

SATGraph-SAT-v0:
  # Thesis 4.2.2: 1 to 6 unknown targets, 800 steps.
  # Thesis Table 4.1, read as RLlib's PPO settings: 8000 samples per rollout over all envs
  # (8 envs x 1000 steps), minibatch 128, 30 epochs. SB3 differs from RLlib in two ways:
  # target_kl stops the epochs early once the KL exceeds 1.5 x target_kl (RLlib instead
  # adapts a KL penalty, which SB3 does not have), and vf_clip (0.2 in the table) maps to
  # no value clipping, SB3's default, as RLlib's vf_clip_param clips the value loss scale.
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64)"
  n_envs: 8
  n_timesteps: !!float 3e6
  n_steps: 1000
  batch_size: 128
  n_epochs: 30
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 2e-4
  vf_coef: 0.5
  clip_range: 0.2
  ent_coef: 0.01
  target_kl: 0.01
  # Episode statistics of `info` in the monitor CSV and in TensorBoard.
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.MaskableGraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1

SATGraph-Team-v0:
  # A team of robots (MODEL.md 11): SATGraph-SAT-v0 with num_robots robots (2 by default;
  # --env-kwargs num_robots:4). One policy shared by every robot: satgraph-train builds
  # the envs as a TeamVecEnv, one slot per robot (SATGraphExperimentManager),
  # so n_envs counts team envs, a rollout holds n_envs x num_robots x n_steps samples (8000
  # with two robots, as for one robot above) and n_timesteps counts samples (robot steps).
  # team_column: the policy reads the 7th node column, the other robots on each node.
  # --env-kwargs replaces env_kwargs: repeat reward_scale with num_robots.
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64, team_column=True)"
  n_envs: 4
  n_timesteps: !!float 3e6
  n_steps: 1000
  batch_size: 128
  n_epochs: 30
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 2e-4
  vf_coef: 0.5
  clip_range: 0.2
  ent_coef: 0.01
  target_kl: 0.01
  # One monitor line per team episode (its return is every robot's).
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.MaskableGraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1
    num_robots: 2
