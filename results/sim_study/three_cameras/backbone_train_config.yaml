dataset:
  repo_id: local/study_data_free
  root: <work>/data_free/dataset
policy:
  device: cpu
  push_to_hub: false
  metric_waypoint_spacing: 0.2
  fps: 1
  scheduler_warmup_steps: 100
  batch_norm_momentum: 0.01
  train_on_episode_starts: false
  image_encoder: conv4
  cpu_threads: 2
  type: gnm
  optimizer_lr: 0.001
  contexts_per_window: 4
  goals_per_context: 2
  scheduler_decay_steps: 5500
  distance_at_episode_ends: true
steps: 5500
batch_size: 16
num_workers: 1
log_freq: 137
save_freq: 500
seed: 1000
output_dir: <work>/backbone/run
