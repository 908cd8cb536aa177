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
  kappa: 50.0
  tau_s: 0.5
  condition: discrete
  barriers:
    - {type: wall, normal: [-1.0, 0.0, 0.0], offset: -0.18, frame: tool}
