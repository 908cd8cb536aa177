name: maze2d
description: >
  Maze2D planning benchmark of the CBF-FM paper (Table II): D4RL maze2d-large layout run in
  gymnasium_robotics' PointMaze_Large-v3, two obstacles unseen in training (a unit circle
  and an order-4 superellipse, the peers' b1 and b2), fixed start and goal, H = 384 waypoints.
  A flow-matching trajectory planner (temporal U-Net) samples plans conditioned on start and
  goal; CBF-FM, SafeDiffuser (RoS/ReS/TVS) and SafeFlowMatcher correct the same sampler.
env:
  robot: point
  task: maze2d
  fps: 100               # PointMaze steps at dt = 0.01 s
  max_episode_steps: 1000
dataset:
  repo_id: barrierflow/maze2d
  episodes: 1500
  seed: 0
policy:
  type: planner          # the temporal U-Net planner (barrierflow.policies.planner)
  chunk_size: 384        # H, the plan's waypoints
  num_steps: 256         # Euler steps of the peers' setting; --set policy.num_steps=16 is the fast one
train:
  dataset: data/maze2d   # barrierflow collect maze2d --out data/maze2d
  steps: 2500
  batch_size: 16
  lr: 1.0e-3
  warmup_steps: 100
  val_every: 500
  checkpoint_every: 1000
  val_fraction: 0.05
  val_batches: 4
  log_every: 20
eval:
  checkpoint: checkpoints/maze2d   # shipped; a `barrierflow fit` run directory works too
  start: [0.949, 2.936]            # D4RL world coordinates (q0, q1): cell (1, 3)
  goal: [7.0, 9.0]                 # the 'G' cell of maze2d-large
  trap_jump: 0.20                  # a jump > 0.20 between waypoints in [-1, 1] coordinates
  accel_dt: 0.01
  fast_steps: 16                   # the fast setting: --set policy.num_steps=16
safety:
  method: cbf_fm
  alpha: 5.0
  kappa: 1.25           # 768 waypoint-barrier terms: a smoother soft-min needs fewer cuts (5: 14.8 a plan, 2.5: 8.8, 1.25: 5.4)
  tau_s: 0.7            # the plan's route is formed by then; the chunk smoothing below bends it around
  condition: discrete
  recovery: finite_time
  margin: 0.1           # the climb's end level: at 256 steps a plan held at 0.02 is torn by the last step's correction
  pinned: [0, -1]       # the planner's inpainted start and goal: the QP holds them, its smoothing sees the true ends
  barriers:
    - {type: sphere, center: [4.5, 5.3], radius: 1.0}
    - {type: superellipse, center: [1.5, 4.8], order: 4, radius: 1.0}
  # The paper's chunk smoothing λ‖D y‖² (eq_fm_cbf_const) on the flow's prediction of the final plan:
  # without it the QP pushes each waypoint out along its own ∇h, the part of a plan crossing an
  # obstacle splits to its entry and exit points and leaves a jump across (97 % trap at 16 steps);
  # with it the plan detours as a whole. On the prediction, one weight serves every step count (on
  # the iterate, of: chunk, the last step filters the plan by 2λΔτ²: 3000 at 16 steps is 11.72 here,
  # and at 256 steps the plan kept the planner's jitter, curvature above FM's).
  terms:
    - {type: smoothing, weight: 11.72, dt: 1.0, of: prediction}
