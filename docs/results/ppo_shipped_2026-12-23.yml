# PPO hyperparameters for CHICO-HRC-v0 in rl-baselines3-zoo format.
#
# Used by `chico-hrc train ppo` (default config) and, unchanged, by the zoo:
#   python -m rl_zoo3.train --algo ppo --env CHICO-HRC-v0 --gym-packages hrc_env \
#       --conf-file agents/hyperparams/ppo.yml
# Keys other than those the zoo consumes (policy, n_timesteps, n_envs, normalize, env_kwargs,
# env_wrapper, monitor_kwargs) are PPO constructor arguments.
CHICO-HRC-v0:
  policy: MlpPolicy
  n_timesteps: 1000000
  n_envs: 8
  # Observation and reward normalisation; the statistics are saved with the model.
  normalize: {norm_obs: true, norm_reward: true}
  # The policy sees the SeS-GCN forecast (safety="forecast" adds it to the observation, 1596
  # floats) and acts inside the shield that validation chose (docs/results/ppo.md): constant-
  # velocity forecast, clearance margins, alpha 0.05. Contacts cost only while the robot moves
  # (the parked arm is the shield's to clear), and a near miss 0.01 instead of 0.1.
  env_kwargs:
    safety: forecast
    forecaster: sesgcn
    shield: {forecaster: const_velocity, margins: clearance, alpha: 0.05}
    reward: {cost_moving_only: true, near_contact_cost: 0.01}
    # The reported PPO points were trained with the nominal brake (the env now brakes at the
    # protective-stop limits under the verified shield unless told otherwise).
    planner: {stop_limits: nominal}
  env_wrapper:
    # Training operators come from the "train" procedural seed range only (curves use "test").
    - agents.wrappers.ProceduralSplit:
        split: train
    # reward - cost_weight * info["cost"]: same as RewardConfig(cost_weight=...), set from YAML.
    - agents.wrappers.CostPenalty:
        cost_weight: 1.0
  # The zoo puts its Monitor inside env_wrapper, so it logs the env's own cumulative keys
  # (chico-hrc train ppo logs these plus the episode cost and minimum separation).
  # (A string because SB3's Monitor needs a tuple, which YAML cannot write; the zoo evaluates it.)
  monitor_kwargs: "dict(info_keywords=('collisions', 'cycles_completed', 'time_stopped_s', 'safety_interventions'))"
  n_steps: 512
  batch_size: 256
  n_epochs: 5
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  # std 0.2 around the mean (with `chico-hrc train ppo --initial-action 1.0`: full speed);
  # -0.5 (std 0.61) lost a third of a cycle per minute.
  policy_kwargs: {net_arch: [256, 256], log_std_init: -1.6}
