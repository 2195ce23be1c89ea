# rl-zoo3 hyperparameters for PPO on the servo-pendulum envs (the Scaled ids: actions in [-1, 1]
# times max_voltage). Measured at 100k steps, the mean length of the last 20 episodes over seeds
# 1, 2, 3: 955, 941, 954 (of 1000). Why these: `servo-pendulum rl train`'s defaults
# (rl_envs.DEFAULT_HYPERPARAMS["ppo"]: batch 256) reached a logged mean of 446 (seed 1); 32
# minibatches of 64 per 2,048-step rollout, as CleanRL's PPO takes, and normalised rewards learned
# on 2 of 3 seeds (last 20 episodes 1000, 179, 1000); a first policy std of e^-1 (0.37 in [-1, 1],
# 8.8 V) rather than SB3's 1 on all three. Run, with this package installed:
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
  policy_kwargs: "dict(log_std_init=-1.0)"

ServoPendulumSurrogateScaled-v0:
  <<: *servo-pendulum
