dataset:
  repo_id: local/study_data_boxes
  root: ../studywork/data_boxes/dataset
policy:
  device: cpu
  push_to_hub: false
  metric_waypoint_spacing: 0.2
  fps: 1
  scheduler_warmup_steps: 120
  batch_norm_momentum: 0.1
  train_on_episode_starts: true
  image_encoder: conv4
  cpu_threads: 2
  type: safernav
  backbone: gnm
  vint_checkpoint: ../studywork/backbone/run/checkpoints/004500/pretrained_model
  optimizer_lr: 0.0003
  contexts_per_window: 4
  goals_per_context: 2
  seg_cell_batch_norm: true
  freeze_seg_encoder: true
steps: 1200
batch_size: 16
num_workers: 1
log_freq: 30
save_freq: 109
seed: 1000
output_dir: ../studywork/safernav/seed1000/run
