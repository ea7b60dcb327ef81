# Stage 2 (SceneCo + voxel ViT, prior preservation) on the embedded world, sized for a 2-core CPU.
#   sceneadapt fit -c recipes/demo/stage2_sceneco.yaml
seed_everything: 12
model:
  class_path: sceneadapt.stages.SceneAware
  init_args:
    base_ckpt: runs/demo/stage0/checkpoints/last.ckpt
    adapters: runs/demo/stage1_cakey/checkpoints/adapters-last.safetensors
    sceneco:
      scene_tokens: patch
      heads: 4
      mask_text_token: true
      # each frame's query carries a code of where its root is (from x_t), each patch's key where the patch
      # is, in metres, so a frame can attend to the patches around it (docs/scene.md, "Where tokens and
      # queries are"; the paper's queries carry no position: query_position: none)
      query_position: root
    vit:
      width: 128
      depth: 2
      heads: 4
      patch_size: 6
      grid_size: 24
      pos_encoding: metric          # patch positions in metres (the paper's ViT: learned)
    grid_extent: ${data.init_args.grid_extent}   # the local grid's canonical box: the data's (docs/scene.md)
    keyframe_stride: 40
    # half the scene samples with no keyframes (the paper: always keyframes): text + scene sampling has none,
    # and with keyframes always the scene model learns no avoidance with no text at this budget
    # (benchmarks/RESULTS.md, "The quick demo's Stage 2: 1,000 steps, half the scene samples
    # keyframe-free"). demo-full's Stage 2 trains the same way.
    keyframe_free_prob: 0.5
    prior_loss: true
    prior_weight: 1.0
    text_drop: 0.1
    scene_drop: 0.1
    optim:
      lr: 4.0e-4
      warmup_steps: 50
      decay: cosine
    # what `generate` / the pipeline sample this model with unless told (the adapter file carries it): the
    # evaluation's weights and its interval, no guidance at the pure-noise step (recipes/eval/demo.yaml)
    sampling:
      steps: 20
      w_t: 2.5
      w_s: 0.5
      guidance_interval: [0.0, 100.0]
data:
  class_path: sceneadapt.datamodules.SceneAdaptDataModule
  init_args:
    # x, y, z in metres around the frame-0 pelvis, facing +z, fitted to the clips (benchmarks/bench_grid_extent.py):
    # it holds most of the evaluation and Stage 2 clips' pelvis frames (benchmarks/RESULTS.md, "Embedded
    # world: rooms, detours, collisions and local grid coverage"); y stops at 2.0 m, where the scene volume
    # does (no layer empty in every grid); cells 27 x 8 x 28 cm
    grid_extent: [-3.2, 3.2, 0.0, 2.0, -3.0, 3.8]
    root: data/world
    scene_batch_size: 16
    prior_batch_size: 16
    num_workers: 0
    text_encoder: minilm
    max_frames: 120
    clip_frames: 120
    # length-bucketed batches for the text-motion prior stream, each batch's loss weighed by its frames
    # (datamodules/bucketing.py; benchmarks/RESULTS.md, "Length-bucketed, frame-weighted batches")
    prior_bucket_pool: 20
    # scene clips split by room (held-out val/test rooms, the evaluation set's start poses in the test
    # rooms) from 10 rooms on, else by sequence (docs/scene.md, "Splits and augmentation")
    split_by: auto
    # probability of a training scene clip served mirrored, motion and grid together (0 = off); the clips'
    # window stride is clip_stride (default clip_frames; 60 = windows overlapping by half, about twice the clips)
    mirror_prob: 0.5
    clip_stride: 60
trainer:
  # steps sized for `make demo` in 30 min on a 2-core AVX2 CPU (benchmarks/RESULTS.md, "`make demo` wall time")
  max_steps: 1000
  gradient_clip_val: 1.0
  val_check_interval: 500
  check_val_every_n_epoch: null
  limit_val_batches: 2
  log_every_n_steps: 25
  default_root_dir: runs/demo/stage2_sceneco
  enable_model_summary: false
