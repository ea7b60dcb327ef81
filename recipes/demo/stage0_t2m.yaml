# Stage 0 on the embedded world, sized for a 2-core CPU: MDM's design at a smaller width/depth and 6-second
# windows, the 50-step cosine schedule (MDM's 50-step variant), the same losses. Width, depth and batch are the
# best point of a measured size/steps trade-off at this budget: on a 2-core CPU more, cheaper steps beat a wider
# or deeper model (benchmarks/RESULTS.md, "Stage 0's size against steps at the demo's budget").
#   make demo   (or: sceneadapt synth data/world --size full && sceneadapt fit -c recipes/demo/stage0_t2m.yaml)
seed_everything: 10
model:
  class_path: sceneadapt.stages.TextToMotion
  init_args:
    text_encoder: ${data.init_args.text_encoder}
    backbone:
      latent_dim: 128
      num_layers: 4
      num_heads: 4
      ff_size: 256
      dropout: 0.0   # a few thousand clips and a short run: no need for MDM's 0.1, and dropout costs CPU time each step
      cond_mask_prob: 0.1
    diffusion:
      steps: 50
      # EDM preconditioning with a small σ_d: the identity is free below σ ≈ σ_d (the last ~5 of 50 steps)
      # and the network predicts x0 above it, so the noise that a 128-d latent cannot cancel in 263-d
      # features stays below σ_d / 2. At this budget it reproduces a clean clip far better than MDM's x0
      # output (the paper's, the default elsewhere), with a lower FID and waves learnt
      # (benchmarks/RESULTS.md, "Denoiser parameterisation: x0 against EDM")
      parameterisation: edm
      sigma_data: 0.2
    abs_root: ${data.init_args.abs_root}
    max_frames: ${data.init_args.max_motion_length}
    mask_frames: true
    losses:
      lambda_joints: 1.0
      lambda_vel: 100.0
    # a short CPU run: a larger rate with a warmup and a cosine decay (the paper: constant 1e-4 for
    # 500k+ steps); benchmarks/RESULTS.md, "Learning-rate schedule and the Stage 1 keyframe term"
    optim:
      lr: 1.0e-3
      warmup_steps: 100
      decay: cosine
    sampling:
      w_t: 2.5
      steps: 20
      # no guidance at the first, pure-noise step (t = 49, σ ≈ 1015; the next is 32): there D(T) and D(∅) are
      # the corpus's conditional and unconditional means, and the samplers carry the extrapolated mean through
      # the run, which averages a jump's flights into a bob (docs/sampling.md; benchmarks/RESULTS.md,
      # "No guidance at the pure-noise step"). The same interval is in recipes/eval/demo.yaml.
      guidance_interval: [0.0, 100.0]
data:
  class_path: sceneadapt.datamodules.HumanML3DDataModule
  init_args:
    root: data/world/humanml3d
    batch_size: 16
    num_workers: 0
    abs_root: true
    text_encoder: minilm
    max_motion_length: 120   # 6 s windows keep a CPU step short; the paper's 196 in recipes/stage0_t2m.yaml
    # length-bucketed batches, each batch's loss weighed by its frames (datamodules/bucketing.py): fewer
    # padded frames a step (benchmarks/RESULTS.md, "Length-bucketed, frame-weighted batches")
    bucket_pool: 20
trainer:
  # steps sized for `make demo` in 30 min on a 2-core AVX2 CPU (benchmarks/RESULTS.md, "`make demo` wall time")
  max_steps: 4900
  val_check_interval: 2450
  check_val_every_n_epoch: null
  limit_val_batches: 2
  log_every_n_steps: 25
  default_root_dir: runs/demo/stage0
  enable_model_summary: false
