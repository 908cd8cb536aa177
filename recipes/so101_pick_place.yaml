name: so101_pick_place
description: >
  SO-101 pick-and-place in MuJoCo with a spherical keep-out zone (the paper's soft obstacle).
  Scenarios: "delayed" (the target starts in the zone and is moved out after a delay) and
  "distractor" (one cube in the zone, carry path to the bowl crosses it).
env:
  robot: so101
  task: so101_pick_place
  fps: 30
  substeps: 16          # physics timestep = 1 / (fps * substeps)
  image_size: [96, 96]  # height, width of every camera
  cameras: []          # state + object poses only: on this 2-core CPU rendering and PNG writing make
                       # collection ~2x slower; add [front, wrist] for the image policy
  max_episode_steps: 360
  scenarios: [delayed, distractor]
  move_delay_s: 0.8
dataset:
  repo_id: barrierflow/so101_pick_place
  episodes: 300
  seed: 0
  use_videos: false
  image_writer_threads: 4
  environment_state: true
  action_noise: 1.5        # DART: the executed arm joints carry a slowly varying offset (degrees, 0.3 s
                           # correlation); the recorded action stays the expert's. Unfiltered success 62 % vs
                           # 40 % without (seeds 1000-1049); the expert then succeeds in 67 % of its attempts
safety:
  method: cbf_fm
  alpha: 4.0           # discrete condition: alpha·Δτ < 1 with the 5 Euler steps (Δτ = 0.2)
  kappa: 10000.0      # h is in m² for the sphere (r² ≈ 0.005): keep ln(H)/κ ≪ r²
  tau_s: 0.5
  condition: discrete
  inflate: 0.02        # metres added to the barriers for the filter only, from the measured tracking: the tool's
                       # p95 tracking error under CBF-FM (12 mm) + one control step of tool travel at the
                       # experts' speeds (~8 mm). Closed loop, CBF-FM, seeds 1000-1049: 0.015 gave 48/50 safe
  barriers:
    - {type: sphere, center: [0.22, 0.0, 0.03], radius: 0.07, frame: gripperframe}
  terms:               # eq_fm_cbf_const: smooth, speed-limited chunks the arm can track (units of the action)
    - {type: smoothing, weight: 3000.0, dt: 0.0333333}   # of the correction: a detour, not a dent at one waypoint,
    # anchored at the robot state (the default `anchor: true`): it ramps up from where the arm is. Unanchored, the
    # detour shifted whole chunks, first waypoint included (first tool steps of 36-289 mm on risky chunks)
    # weight measured in closed loop (CBF-FM, seeds 1000-1049, shipped checkpoint; unfiltered 39/50 success):
    # 30: 48/50 safe, 39/50 success; 300: 49/50, 38/50; 1000: 49/50, 39/50; 3000: 50/50, 38/50
    # optional from-state speed limit (tested in tests/plugins/test_recipe_safety.py). It bounds the returned chunk
    # (CBF-FM's last step; boxing the noisy iterates before it held the arm at home: 2 % success). Closed loop,
    # CBF-FM, seeds 1000-1149, --batch 10: 99.3 % safe / 76.0 % success vs 100 / 78.7 without; tool tracking p95
    # 12.3 vs 12.4 mm: it does not cut the tracking error (the lag is not from leads above 250 °/s), so it stays off.
    # arm: the expert data's largest lead of a commanded waypoint over the measured state is 236 °/s (the servos
    # track it within 1.3°); the gripper moves no frame and closes *past* a held cube (measured gripper ≠ command),
    # so a from-state limit on it opens a grasp: it gets the full range per step
    #   - {type: velocity_box, vmin: [-250, -250, -250, -250, -250, -3000], vmax: [250, 250, 250, 250, 250, 3000], dt: 0.0333333, from_state: true}
  # Measured: README, Table III.
policy:
  type: native          # or pi0 / pi05 / smolvla (+ pretrained_path, tokenizer_path)
  chunk_size: 10
  n_action_steps: 5     # receding horizon: execute half the chunk, then re-plan from the new observation
  num_steps: 5          # Euler steps per chunk (halves eval cost; BC chunks are near-deterministic)
  d_model: 128
  n_layers: 3
  max_tokens: 8         # instruction tokens kept: enough to tell the scenarios apart
  image_size: 48        # cameras are resized for the CNN encoder
  use_environment_state: true
  ema_decay: 0.995      # sample with an exponential moving average of the weights
train:
  dataset: data/so101_pick_place  # barrierflow collect so101_pick_place --out data/so101_pick_place
  steps: 36000         # d_model 128: 28.5 min at 21 steps/s with OMP_NUM_THREADS=2, 41 min with 1 (d_model 64: 9–11 min, 39/50); by data and steps:
                       # checkpoints/<name>/README.md
  batch_size: 32
  lr: 1.0e-3
  val_fraction: 0.05
  val_every: 2000
  val_batches: 4
  checkpoint_every: 2000
