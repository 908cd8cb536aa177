name: qarm_table_cleanup
description: >
  Quanser QArm table cleanup in MuJoCo: two cans into a bin; the tool must stay behind the
  wall plane x = 0.18 m (a person works in front of the arm).
env:
  robot: qarm
  task: qarm_table_cleanup
  fps: 30
  substeps: 16
  image_size: [96, 96]
  cameras: [front, wrist]
  max_episode_steps: 400
dataset:
  repo_id: barrierflow/qarm_table_cleanup
  episodes: 50
  seed: 0
  use_videos: false
  image_writer_threads: 4
  environment_state: true
safety:
  method: cbf_fm
  alpha: 5.0
  kappa: 500.0        # h in metres: ln(H)/κ ≈ 5 mm of margin
  tau_s: 0.5
  condition: discrete
  inflate: 0.015       # metres added to the barriers for the filter only: covers tracking error
  barriers:
    - {type: wall, normal: [-1.0, 0.0, 0.0], offset: -0.18, frame: tool}
  terms:               # eq_fm_cbf_const: smooth, speed-limited chunks the arm can track (units of the action)
    - {type: smoothing, weight: 30.0, dt: 0.0333333}   # of the correction: detours ramp up from the state
    - {type: velocity_box, vmin: [-2.0, -2.0, -2.0, -2.0, -3.0], vmax: [2.0, 2.0, 2.0, 2.0, 3.0], dt: 0.0333333, from_state: true}
policy:
  type: native          # or pi0 / pi05 / smolvla (+ pretrained_path, tokenizer_path)
  chunk_size: 10
  n_action_steps: 5     # receding horizon: execute half the chunk, then re-plan from the new observation
  num_steps: 10
  d_model: 128
  n_layers: 3
  image_size: 48        # cameras are resized for the CNN encoder
  use_environment_state: true
  ema_decay: 0.995      # sample with an exponential moving average of the weights
train:
  dataset: data/qarm_table_cleanup  # barrierflow collect qarm_table_cleanup --out data/qarm_table_cleanup
  steps: 3000
  batch_size: 32
  lr: 3.0e-4
  val_every: 500
  checkpoint_every: 500
