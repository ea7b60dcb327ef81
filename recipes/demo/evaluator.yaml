# The contrastive evaluator on the embedded world, sized for a 2-core CPU, with length-bucketed batches.
# Relative features (abs_root: false): see recipes/evaluator.yaml. 160 steps: its validation R-P@3 on real
# motion is as high as with more steps (benchmarks/RESULTS.md, "The demo's evaluator").
#   sceneadapt fit -c recipes/demo/evaluator.yaml
seed_everything: 20
model:
  class_path: sceneadapt.metrics.evaluator.ContrastiveEvaluator
  init_args:
    text_encoder: ${data.init_args.text_encoder}
    width: 256
    layers: 2
    heads: 4
    embed_dim: 256
    dropout: 0.1
    downsample: 4
    temperature: 0.07
    lr: 5.0e-4
    weight_decay: 0.01
data:
  class_path: sceneadapt.datamodules.HumanML3DDataModule
  init_args:
    root: data/world/humanml3d
    batch_size: 64
    num_workers: 0
    abs_root: false
    text_encoder: minilm
    # length-bucketed batches padded to their longest clip (datamodules/bucketing.py): ~55% fewer frames a
    # step at 196. The contrastive loss is one term per clip, so bucketing changes only which clips are each
    # other's negatives (the diffusion stages' recipes also weigh each bucketed batch's loss by its frames)
    bucket_pool: 20
trainer:
  max_steps: 160
  val_check_interval: 80
  check_val_every_n_epoch: null
  limit_val_batches: 4
  log_every_n_steps: 25
  gradient_clip_val: 1.0
  default_root_dir: runs/demo/evaluator
  enable_model_summary: false
