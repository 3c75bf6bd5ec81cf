# rl_zoo3 hyper-parameters of the shipped agent (controllers/rl/pretrained): residual SAC on the hand-tuned PID.
# The same values as controllers/rl/config.py (tests/test_zoo.py checks that they agree); docs/rl.md has the command:
#   python -m rl_zoo3.train --gym-packages pam_gym --env PAMPosition-v0 --algo sac \
#       -conf controllers/rl/zoo/sac.yml --seed 0 --num-threads 1 --device cpu
# rl_zoo3 gives every training env the same keywords, so these all run the nominal plant
# (pam-gym train-rl alternates it with the bench preset, which YAML cannot express).
PAMPosition-v0:
  n_timesteps: 50000          # the shipped agent is the 50 000-step one of its run (its best validation score)
  n_envs: 8
  policy: MlpPolicy
  policy_kwargs: "dict(net_arch=[64, 64])"
  learning_rate: 0.0003
  buffer_size: 300000
  learning_starts: 5000
  batch_size: 256
  tau: 0.005
  gamma: 0.995                # a 0.2 s horizon at the 1 ms control period
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  use_sde: true               # gSDE, its noise redrawn every 64 ms: white noise at 1 kHz is filtered away by the valve
  sde_sample_freq: 64
  normalize: "dict(norm_obs=True, norm_reward=True, clip_obs=10.0)"   # VecNormalize; its gamma is the one above
  env_kwargs:
    dt: 0.001                 # control period [s]
    physics_dt: 0.001         # RK4 step [s]
    episode_seconds: 10.0
    reference: random         # random feasible multisines, a new one every reset
    mass_range: [3.0, 7.0]    # [kg], drawn at every reset
    start_position_range: [0.0, 0.085]   # [m], rest position drawn at every reset (0-85 % of the 0.1 m stroke)
  env_wrapper:
    # the agent's action a in [-1, 1] is a correction on a fixed PID: opening = PID + 2 mm^2 x a
    - controllers.rl.residual.ResidualPIDWrapper:
        gains: {kp: 2.0, ki: 6.0, kd: 0.1}   # error in mm -> opening in mm^2
        residual_limit: 2.0                  # [mm^2]
