# rl-zoo3 hyperparameters for PPO on the servo-pendulum envs (the Scaled ids: actions in [-1, 1]
# times max_voltage). `servo-pendulum rl train`'s defaults (rl_envs.DEFAULT_HYPERPARAMS["ppo"]:
# 8 envs x 256 steps, batch 256) reached a mean episode length of 446 by 100k steps (seed 1); these
# take 32 minibatches of 64 per 2,048-step rollout, as CleanRL's PPO does. Run, with this package
# installed:
#   python -m rl_zoo3.train --algo ppo --gym-packages servo_pendulum.envs \
#       --env ServoPendulumScaled-v0 --conf-file examples/rl-zoo3/ppo.yml -n 100000 --seed 1
# (for the surrogate: --env ServoPendulumSurrogateScaled-v0 with SERVO_PENDULUM_SURROGATE_MODEL=model.npz).
ServoPendulumScaled-v0: &servo-pendulum
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  n_steps: 256
  batch_size: 64
  n_epochs: 10
  learning_rate: lin_3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0

ServoPendulumSurrogateScaled-v0:
  <<: *servo-pendulum
