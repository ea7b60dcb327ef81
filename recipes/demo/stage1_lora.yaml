# Stage 1 baseline "MDM + LoRA" (Table 3) on the embedded world, sized for a 2-core CPU.
#   sceneadapt fit -c recipes/demo/stage1_lora.yaml
seed_everything: 11
model:
  class_path: sceneadapt.stages.Inbetweening
  init_args:
    base_ckpt: runs/demo/stage0/checkpoints/last.ckpt
    adapter: lora
    lora:
      rank: 16
      alpha: 16.0
    keyframe_stride: 20
    optim:
      lr: 1.0e-3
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
  # steps sized for `make demo` in 30 min on a 2-core AVX2 CPU (benchmarks/RESULTS.md, "`make demo` wall time")
  max_steps: 250
  val_check_interval: 125
  check_val_every_n_epoch: null
  limit_val_batches: 2
  log_every_n_steps: 25
  default_root_dir: runs/demo/stage1_lora
  enable_model_summary: false
