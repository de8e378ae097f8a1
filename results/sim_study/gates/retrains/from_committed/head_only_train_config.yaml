dataset:
  repo_id: local/study_data_free
  root: ../sw/bb2/work/data_free/dataset
policy:
  device: cpu
  push_to_hub: false
  metric_waypoint_spacing: 0.2
  fps: 1
  scheduler_warmup_steps: 50
  batch_norm_momentum: 0.01
  train_on_episode_starts: false
  image_encoder: conv4
  cpu_threads: 2
  type: gnm
  optimizer_lr: 0.001
  contexts_per_window: 4
  goals_per_context: 2
  distance_at_episode_ends: true
  train_distance_head_only: true
  gnm_checkpoint: results/sim_study/backbone_from_scratch/pretrained_model_003500
steps: 1000
batch_size: 16
num_workers: 1
log_freq: 50
save_freq: 250
seed: 1000
output_dir: ../sw/bb7/run
