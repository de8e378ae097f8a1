dataset:
  repo_id: local/free240
  root: ../train_work/free240
policy:
  type: vint
  device: cpu
  push_to_hub: false
  metric_waypoint_spacing: 0.2
  fps: 1
  scheduler_warmup_steps: 25
  batch_norm_momentum: 0.1
  train_on_episode_starts: true
steps: 450
batch_size: 16
num_workers: 1
log_freq: 10
save_freq: 75
seed: 1000
output_dir: ../train_work/vint_b0
wandb:
  enable: false
