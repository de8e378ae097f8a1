# The paper's SAFER-Nav fine-tune on HuRoN (safer-nav.tex §4.5 Training Details).
# Use with:  lerobot-train --config_path=$(safernav-sim configs)/huron_finetune.yaml --policy.vint_checkpoint=vint.safetensors
# and point dataset.root at the output of `safernav-convert` (README: "HuRoN to a LeRobotDataset").
dataset:
  repo_id: local/huron_safernav
  root: data/huron_safernav
policy:
  type: safernav
  device: cuda
  vint_checkpoint: null               # pass the released ViNT weights (vint.pth -> safetensors, see README)
  metric_waypoint_spacing: 0.255      # HuRoN/SACSoN, ViNT's data_config.yaml
  fps: 4                              # ViNT's processing samples SACSoN at 4 Hz
  lambda_d: 0.005                     # §4.5 loss weights
  lambda_a: 0.5
  lambda_s: 0.3
  optimizer_lr: 1.0e-4                # §4.5: AdamW at 1e-4 ...
  scheduler_warmup_steps: 6798        # ... cosine decay, 3-epoch linear warm-up: 3 x ceil(145,000 / 64)
  push_to_hub: false
batch_size: 64                        # §4.5
steps: 67980                          # 30 epochs x ceil(145,000 samples / 64) = 30 x 2,266 (§4.5: ~145k samples)
num_workers: 12                       # ViNT's; each sample decodes 26 RGB frames and 26 masks
log_freq: 200
save_freq: 6798                       # a checkpoint every 3 epochs
seed: 0
output_dir: outputs/safernav_huron
