# Fine-tuning recipe: PPO from a model of `satgraph-imitate` (behaviour cloning + DAgger).
#
#   satgraph-imitate --env SATGraph-SAT-v0 --expert greedy --out logs/imitate/sat.zip
#   satgraph-train --algo ppo --env SATGraph-SAT-v0 --conf-file ppo_finetune \
#       -i logs/imitate/sat.zip -n 200000 --seed 1
#
# satgraph-imitate reads env_kwargs, policy_kwargs and gamma from here, so the cloned model
# has the observation and network that this fine-tuning expects (rl-zoo keeps the loaded
# model's policy_kwargs with -i). Against ppo.yml: a smaller step size (1e-4), a tighter
# clip (0.1), 5 epochs and no entropy bonus keep PPO's first updates close to the cloned
# policy, whose critic was fitted to the returns during cloning. The observation adds the
# three extra channels of MODEL.md 7 (belief mass, one look's expected gain, and the best
# gain per step of travel) and the abstract node starts from the pooled place features.
# --env-kwargs replaces env_kwargs: repeat observation_channels and reward_scale with it.

SATGraph-v0:
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64, abstract_input='pooled', observation_channels=('belief_mass', 'view_gain', 'reach_gain'))"
  n_envs: 8
  n_timesteps: !!float 2e5
  n_steps: 500
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-4
  vf_coef: 0.5
  clip_range: 0.1
  ent_coef: 0.0
  target_kl: 0.01
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.GraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1
    observation_channels: ['belief_mass', 'view_gain', 'reach_gain']

SATGraph-Search-v0:
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64, abstract_input='pooled', observation_channels=('belief_mass', 'view_gain', 'reach_gain'))"
  n_envs: 8
  n_timesteps: !!float 2e5
  n_steps: 500
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-4
  vf_coef: 0.5
  clip_range: 0.1
  ent_coef: 0.0
  target_kl: 0.01
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.GraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1
    observation_channels: ['belief_mass', 'view_gain', 'reach_gain']

SATGraph-Track-v0:
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64, abstract_input='pooled', observation_channels=('belief_mass', 'view_gain', 'reach_gain'))"
  n_envs: 8
  n_timesteps: !!float 2e5
  n_steps: 500
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-4
  vf_coef: 0.5
  clip_range: 0.1
  ent_coef: 0.0
  target_kl: 0.01
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.GraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1
    observation_channels: ['belief_mass', 'view_gain', 'reach_gain']

SATGraph-SAT-v0:
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64, abstract_input='pooled', observation_channels=('belief_mass', 'view_gain', 'reach_gain'))"
  n_envs: 8
  n_timesteps: !!float 2e5
  n_steps: 500
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-4
  vf_coef: 0.5
  clip_range: 0.1
  ent_coef: 0.0
  target_kl: 0.01
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.GraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1
    observation_channels: ['belief_mass', 'view_gain', 'reach_gain']

# PRM graphs of the same maps (MODEL.md 12): 12 move slots, the neighbours by bearing.
SATGraph-SAT-PRM-v0:
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64, abstract_input='pooled', observation_channels=('belief_mass', 'view_gain', 'reach_gain'))"
  n_envs: 8
  n_timesteps: !!float 2e5
  n_steps: 500
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-4
  vf_coef: 0.5
  clip_range: 0.1
  ent_coef: 0.0
  target_kl: 0.01
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.GraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1
    observation_channels: ['belief_mass', 'view_gain', 'reach_gain']

SATGraph-Team-v0:
  # Fine-tuning of a team model warm-started from a single-robot model
  # (sb3_satgraph.training.team.team_model_from_single; scripts/train_team_model.py):
  # n_envs team envs of num_robots robots, one TeamVecEnv slot per robot, so a rollout
  # holds 4 x 2 x 500 = 4000 robot steps. --env-kwargs replaces env_kwargs: repeat them.
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64, abstract_input='pooled', observation_channels=('belief_mass', 'view_gain', 'reach_gain'), team_column=True)"
  n_envs: 4
  n_timesteps: !!float 2e5
  n_steps: 500
  batch_size: 256
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 1e-4
  vf_coef: 0.5
  clip_range: 0.1
  ent_coef: 0.0
  target_kl: 0.01
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.GraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1
    num_robots: 2
    observation_channels: ['belief_mass', 'view_gain', 'reach_gain']
