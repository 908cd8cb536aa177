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
  cameras: [front, wrist]
  max_episode_steps: 360
  scenarios: [delayed, distractor]
  move_delay_s: 0.8
dataset:
  repo_id: barrierflow/so101_pick_place
  episodes: 50
  seed: 0
  use_videos: false
  image_writer_threads: 4
  environment_state: true
safety:
  method: cbf_fm
  alpha: 5.0
  kappa: 10000.0      # h is in m² for the sphere (r² ≈ 0.005): keep ln(H)/κ ≪ r²
  tau_s: 0.5
  condition: discrete
  inflate: 0.015       # metres added to the barriers for the filter only: covers tracking error
  barriers:
    - {type: sphere, center: [0.22, 0.0, 0.03], radius: 0.07, frame: gripperframe}
  terms:               # eq_fm_cbf_const: smooth, speed-limited chunks the arm can track (units of the action)
    - {type: smoothing, weight: 30.0, dt: 0.0333333}   # of the correction: detours ramp up from the state
    - {type: velocity_box, vmin: [-120, -120, -120, -120, -120, -300], vmax: [120, 120, 120, 120, 120, 300], dt: 0.0333333, from_state: true}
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
  dataset: data/so101_pick_place  # barrierflow collect so101_pick_place --out data/so101_pick_place
  steps: 3000
  batch_size: 32
  lr: 3.0e-4
  val_every: 500
  checkpoint_every: 500
