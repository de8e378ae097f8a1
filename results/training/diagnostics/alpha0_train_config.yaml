dataset:
  repo_id: local/free600
  root: ../tw20/free600
policy:
  type: vint
  device: cpu
  push_to_hub: false
  metric_waypoint_spacing: 0.2
  fps: 1
  scheduler_warmup_steps: 10
  batch_norm_momentum: 0.1
  train_on_episode_starts: true
  image_encoder: mobilenet-v3-small
  cpu_threads: 2
  alpha: 0.0
steps: 150
batch_size: 16
num_workers: 1
log_freq: 10
save_freq: 75
seed: 1000
output_dir: ../tw20/pilot_alpha0
wandb:
  enable: false
