# Stage 1 (CaKey inbetweening) on the embedded world, sized for a 2-core CPU.
#   sceneadapt fit -c recipes/demo/stage1_cakey.yaml
seed_everything: 11
model:
  class_path: sceneadapt.stages.Inbetweening
  init_args:
    base_ckpt: runs/demo/stage0/checkpoints/last.ckpt
    adapter: cakey
    cakey:
      sparse: true
      adaptive: true
      time_embedding: true
      modulator: mlp
      # a quarter of the backbone width (the paper gives no width; CaKeyConfig's default is the backbone's):
      # on the val split it equals the full width within the intervals, and it streams a quarter of the
      # weights per sampler call, which is what CaKey costs at batch 1 (benchmarks/RESULTS.md, "CaKey's
      # width" and "Adapters")
      hidden: 32
    keyframe_stride: 20
    # 800 steps instead of 200k: weight the keyframe rows up (they are ~5% of the frames; see
    # Inbetweening's docstring) and use a warmup + cosine decay. The paper recipe keeps both off.
    keyframe_loss_weight: 20.0
    # Train half of each batch on the sampler's own inputs (x_t = one DDIM step of the model from a
    # noisier step) and weight the keyframe term by EDM's 1/c_out(t)²: without them the keyframes'
    # global root drifts along a sampling run although each step lands near them on q_sample'd inputs
    # (exposure bias). Half, not all, for the demo's Stage 1 time budget. The paper recipe keeps both off.
    # benchmarks/RESULTS.md, "CaKey's keyframe error along a sampling run, and `rollout_prob`"
    keyframe_loss_t_weighting: edm
    rollout_prob: 0.5
    optim:
      lr: 2.0e-3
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
  max_steps: 800
  val_check_interval: 400
  check_val_every_n_epoch: null
  limit_val_batches: 2
  log_every_n_steps: 25
  default_root_dir: runs/demo/stage1_cakey
  enable_model_summary: false
