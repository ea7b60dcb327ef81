# Table 3 baseline "CondMDI" (Cohan et al. 2024): the whole Stage 0 MDM fine-tuned for inbetweening with the
# keyframes and their mask as extra input channels (docs/facts.md §3.2): 20 random keyframes per clip, the
# mask dropped with probability 0.1, the text with Stage 0's dropout, the Stage 0 losses over every frame.
# The Stage 1 recipes' budget: AdamW lr 1e-4, batch 64, 200k steps.
# Required: --model.init_args.base_ckpt=runs/stage0/checkpoints/last.ckpt --data.init_args.root=/path/to/HumanML3D
seed_everything: 10
model:
  class_path: sceneadapt.stages.CondMDI
  init_args:
    # base_ckpt: runs/stage0/checkpoints/last.ckpt   (required)
    num_keyframes: 20
    keyframe_mask_prob: 0.1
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
  default_root_dir: runs/stage1_condmdi
