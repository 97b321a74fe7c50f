# Fine-tuning recipe that lets PPO move a cloned policy: AnchoredPPO (--algo ppo_anchor,
# sb3_satgraph.training.anchored), PPO with a KL penalty towards the model it starts from.
#
#   satgraph-train --algo ppo_anchor --env SATGraph-Track-v0 --conf-file ppo_anchor \
#       -i sb3_satgraph/models/hetero-track.zip -n 120000 --seed 1 --save-freq 8000
#
# With -i the anchor is that file's policy (anchor_path, saved with every checkpoint, so
# --resume RUN_FOLDER keeps anchoring to the cloned model). Against ppo_finetune.yml: three
# times the step size (3e-4), twice the clip (0.2) and 10 epochs, with target_kl only a
# loose guard (0.05) -- ppo_finetune's 1e-4 / 0.1 / 0.01 moved the policy by an approx_kl of
# 0.0004-0.002 per update (median 0.0007; this recipe 0.0038). What keeps the larger steps
# from walking away from the cloned policy is kl_anchor_coef * KL(pi_anchor || pi) in the
# loss (the drift of the whole run, where PPO's clip bounds one update). critic_warmup_updates: the first 2 rollouts train
# only the critic (the policy is unchanged), so it fits PPO's returns before the policy
# moves on its advantages. env_kwargs, policy_kwargs and gamma are ppo_finetune.yml's, so
# a model of satgraph-imitate --conf-file ppo_finetune fine-tunes with either.
# --env-kwargs replaces env_kwargs: repeat observation_channels and reward_scale with it.
# Measured on hetero-track (docs/benchmarks.md, "PPO that moves the cloned policy"; 100
# heldout-track episodes): +0.007 [+0.001, +0.014] J-bar over the cloned start after 120k
# steps, +0.010 [+0.005, +0.015] after 240k, but level with ppo_finetune.yml run for the
# same steps (+0.001 [-0.006, +0.007], +0.002 [-0.004, +0.008]).

SATGraph-v0:
  policy: 'SATGraphPolicy'
  policy_kwargs: "dict(gnn='hetero', hidden_dim=64, abstract_input='pooled', observation_channels=('belief_mass', 'view_gain', 'reach_gain'))"
  n_envs: 8
  n_timesteps: !!float 2e5
  n_steps: 500
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  vf_coef: 0.5
  clip_range: 0.2
  ent_coef: 0.0
  target_kl: 0.05
  kl_anchor_coef: 0.2
  critic_warmup_updates: 2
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
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  vf_coef: 0.5
  clip_range: 0.2
  ent_coef: 0.0
  target_kl: 0.05
  kl_anchor_coef: 0.2
  critic_warmup_updates: 2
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
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  vf_coef: 0.5
  clip_range: 0.2
  ent_coef: 0.0
  target_kl: 0.05
  kl_anchor_coef: 0.2
  critic_warmup_updates: 2
  monitor_kwargs: "dict(info_keywords=('search_entropy', 'track_entropy', 'n_discovered', 'num_targets'))"
  callback: sb3_satgraph.training.callbacks.EpisodeInfoCallback
  # Decodes each rollout's graphs once, not once per epoch and minibatch (same updates).
  rollout_buffer_class: sb3_satgraph.training.buffers.GraphRolloutBuffer
  env_kwargs:
    reward_scale: 0.1
    observation_channels: ['belief_mass', 'view_gain', 'reach_gain']
