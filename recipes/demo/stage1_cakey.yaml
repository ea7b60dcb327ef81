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
      # on the val split it is the full width's equal within the intervals (MJPE(all) 0.202 vs 0.223 m, FID
      # 0.230 vs 0.208, keyframes 0.045 vs 0.043 m) and it streams a quarter of the weights per sampler
      # call (MDM size, B = 1: 4.4% over the bare call against 8.7%). RESULTS.md, "CaKey hidden = d/4"
      hidden: 32
    keyframe_stride: 20
    # 800 steps instead of 200k: weight the keyframe rows up (they are ~5% of the frames; see
    # Inbetweening's docstring) and use a warmup + cosine decay. The paper recipe keeps both off.
    keyframe_loss_weight: 20.0
    # Train half of each batch on the sampler's own inputs (x_t = one DDIM step of the model from a
    # noisier step) and weight the keyframe term by EDM's 1/c_out(t)²: without them the keyframes'
    # global root drifts along a sampling run (0.21 -> 0.51 m) although each step is within 0.07-0.21 m
    # on q_sample'd inputs. Table 3 keyframe MJPE 0.544 -> 0.261 m, MJPE(all) 0.605 -> 0.362 m at
    # ~+27% CPU per step (~7.6 min); rollout_prob 1.0 gives 0.207 / 0.307 m at ~+55% (~9.3 min, over
    # the demo's Stage 1 budget). The paper recipe keeps both off.
    # benchmarks/RESULTS.md ("Issue 13: where CaKey's global keyframe error comes from")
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
    # length-bucketed batches, each batch's loss weighed by its frames (datamodules/bucketing.py): ~30% fewer
    # frames a step; measured through the whole demo in benchmarks/RESULTS.md ("make demo in 30 minutes")
    bucket_pool: 20
trainer:
  # steps sized for `make demo` in 30 min on a 2-core AVX2 CPU (RESULTS.md, "make demo in 30 minutes")
  max_steps: 800
  val_check_interval: 400
  check_val_every_n_epoch: null
  limit_val_batches: 2
  log_every_n_steps: 25
  default_root_dir: runs/demo/stage1_cakey
  enable_model_summary: false
