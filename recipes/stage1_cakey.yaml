# Stage 1: CaKey adapters for inbetweening on a frozen Stage 0 MDM (paper §"Stage 1", Supplementary 8.B):
# null text, keyframe stride s_k = 20 (random phase, first and last frames always keyframes),
# AdamW lr 1e-4, 200k steps, the Stage 0 losses. Only the adapter trains.
# Required: --model.init_args.base_ckpt=runs/stage0/checkpoints/last.ckpt --data.init_args.root=/path/to/HumanML3D
seed_everything: 10
model:
  class_path: sceneadapt.stages.Inbetweening
  init_args:
    # base_ckpt: runs/stage0/checkpoints/last.ckpt   (required)
    adapter: cakey
    cakey:
      sparse: true
      adaptive: true
      time_embedding: true
      modulator: mlp
    keyframe_stride: 20
    optim:
      lr: 1.0e-4
    losses:
      lambda_joints: 1.0
      lambda_vel: 100.0
data:
  class_path: sceneadapt.datamodules.HumanML3DDataModule
  init_args:
    batch_size: 64
    num_workers: 8
    abs_root: true
    text_encoder: minilm
trainer:
  max_steps: 200000
  val_check_interval: 5000
  check_val_every_n_epoch: null
  limit_val_batches: 20
  log_every_n_steps: 100
  default_root_dir: runs/stage1_cakey
