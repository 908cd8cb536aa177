name: qarm_table_cleanup
description: >
  Quanser QArm table cleanup in MuJoCo: two cans into a bin; the tool must stay behind the
  wall plane x = 0.18 m (a person works in front of the arm).
env:
  robot: qarm
  task: qarm_table_cleanup
  fps: 30
  substeps: 16
  image_size: [96, 96]  # height, width of every camera
  cameras: []          # state + object poses only: on this 2-core CPU rendering and PNG writing make
                       # collection ~2x slower; add [front, wrist] for the image policy
  max_episode_steps: 500   # the expert needs ~320 steps; the policy gets ~1.5x
dataset:
  repo_id: barrierflow/qarm_table_cleanup
  episodes: 250
  seed: 0
  use_videos: false
  image_writer_threads: 4
  environment_state: true
  # What the arm executes while the expert demonstrates (the recorded action stays the expert's command,
  # barrierflow.sim.perturb): the states a filtered, imperfect policy visits. Measured (seeds 1000-1049):
  # neither: every filter deadlocks at the wall (0/50 success); filtered half only: CBF-FM 16/50;
  # both: unfiltered 49/50, CBF-FM 48/50 (100 % safe).
  filtered_fraction: 0.5   # half the episodes executed through the E2E-CBF filter (dataset.filter)
  action_noise: 0.03       # DART: radians of slowly varying offset on the executed arm joints
safety:
  method: cbf_fm
  alpha: 4.0           # discrete condition: alpha·Δτ < 1 with the 5 Euler steps (Δτ = 0.2)
  kappa: 500.0        # h in metres: ln(H)/κ ≈ 5 mm of margin
  tau_s: 0.5
  condition: discrete
  inflate: 0.015       # metres added to the barriers for the filter only: covers tracking error
  barriers:
    - {type: wall, normal: [-1.0, 0.0, 0.0], offset: -0.18, frame: tool}
  terms:               # eq_fm_cbf_const: smooth, speed-limited chunks the arm can track (units of the action)
    - {type: smoothing, weight: 30.0, dt: 0.0333333}   # of the correction, anchored at the robot state (the
    # default): a detour ramps up from where the arm is instead of shifting the whole chunk. Closed loop, CBF-FM,
    # seeds 1000-1199, --batch 10: anchored 196/200 success, unanchored 196/200, both 200/200 safe (the 44/50 vs
    # 48/50 measured on seeds 1000-1049 was within what 50 episodes move)
    # optional from-state speed limit (tested in tests/plugins/test_recipe_safety.py); closed loop, CBF-FM, seeds
    # 1000-1049, --batch 10: 50/50 safe, 49/50 success with the default `recovery: finite_time`; without recovery
    # the arm freezes at the wall, with or without the box (README, "Recovery holds the prediction"):
    # arm: the expert data's largest lead over the measured state is 6.5 rad/s (tracked within 0.13 rad); the
    # gripper moves no frame and closes past a held can, so it gets the full range per step
    #   - {type: velocity_box, vmin: [-7.0, -7.0, -7.0, -7.0, -30.0], vmax: [7.0, 7.0, 7.0, 7.0, 30.0], dt: 0.0333333, from_state: true}
  # Measured: README, Table III.
policy:
  type: native          # or pi0 / pi05 / smolvla (+ pretrained_path, tokenizer_path)
  chunk_size: 10
  n_action_steps: 5     # receding horizon: execute half the chunk, then re-plan from the new observation
  num_steps: 5          # Euler steps per chunk (halves eval cost; BC chunks are near-deterministic)
  d_model: 64
  n_layers: 3
  max_tokens: 8         # instruction tokens kept: enough to tell the scenarios apart
  image_size: 48        # cameras are resized for the CNN encoder
  use_environment_state: true
  ema_decay: 0.995      # sample with an exponential moving average of the weights
train:
  dataset: data/qarm_table_cleanup  # barrierflow collect qarm_table_cleanup --out data/qarm_table_cleanup
  steps: 36000         # 9–11 min at 55–65 steps/s (OMP_NUM_THREADS=1, quiet CPU); success by data and steps:
                       # checkpoints/<name>/README.md
  batch_size: 32
  lr: 1.0e-3
  val_fraction: 0.05
  val_every: 2000
  val_batches: 4
  checkpoint_every: 2000
