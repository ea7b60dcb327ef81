# Stage 1 baseline "CondMDI" (Table 3) on the embedded world, sized for a 2-core CPU: the whole Stage 0 MDM
# fine-tuned with the keyframes and their mask as extra input channels (sceneadapt.stages.CondMDI).
#   sceneadapt fit -c recipes/demo/stage1_condmdi.yaml
seed_everything: 11
model:
  class_path: sceneadapt.stages.CondMDI
  init_args:
    base_ckpt: runs/demo/stage0/checkpoints/last.ckpt
    # CondMDI's scheme: 20 random keyframes per clip, the whole mask dropped for a tenth of the clips; the text
    # and its dropout as Stage 0 trains them
    num_keyframes: 20
    keyframe_mask_prob: 0.1
    # every weight trains, so half the LoRA baseline's rate (the demo's Stage 0 ran at 1e-3)
    optim:
      lr: 5.0e-4
      warmup_steps: 50
      decay: cosine
    sampling:
      steps: 20
data:
  class_path: sceneadapt.datamodules.HumanML3DDataModule
  init_args:
    root: data/world/humanml3d
    batch_size: 32
    num_workers: 0
    abs_root: true
    text_encoder: minilm
    max_motion_length: 120
    # length-bucketed batches, each batch's loss weighed by its frames (datamodules/bucketing.py): fewer
    # padded frames a step (benchmarks/RESULTS.md, "Length-bucketed, frame-weighted batches")
    bucket_pool: 20
trainer:
  # the LoRA baseline's steps: both train through the whole backbone, so a step costs about the same
  max_steps: 250
  val_check_interval: 125
  check_val_every_n_epoch: null
  limit_val_batches: 2
  log_every_n_steps: 25
  default_root_dir: runs/demo/stage1_condmdi
  enable_model_summary: false
