dataset:
  repo_id: local/turns400r
  root: work/turns400r
policy:
  type: gnm
  device: cpu
  push_to_hub: false
  metric_waypoint_spacing: 0.2
  fps: 1
  image_encoder: conv4
  encoder_dropout: 0.0
  contexts_per_window: 4
  goals_per_context: 2
  optimizer_lr: 0.001
  scheduler_warmup_steps: 100
  train_on_episode_starts: false
  cpu_threads: 2
steps: 20000
batch_size: 16
num_workers: 1
log_freq: 25
save_freq: 250
seed: 1000
output_dir: work/gnm_recovery
wandb:
  enable: false
