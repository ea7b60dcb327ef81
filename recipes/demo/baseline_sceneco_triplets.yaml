# Table 1 baseline "MDM + SceneCo Layer" (feed-forward, trained on text-scene-motion triplets) on the embedded
# world, sized like the demo's Stage 2 (recipes/demo/stage2_sceneco.yaml).
#   sceneadapt fit -c recipes/demo/baseline_sceneco_triplets.yaml
# SceneCo and the voxel ViT on the frozen demo Stage 0 in one stage, as the paper describes the baseline: no
# Stage 1 (no CaKey), no prior-preservation loss, the scene clips keep their triplet captions (docs/data.md,
# "Text–scene–motion triplets").
seed_everything: 14
model:
  class_path: sceneadapt.stages.SceneAware
  init_args:
    base_ckpt: runs/demo/stage0/checkpoints/last.ckpt
    adapters: null
    adapter: sceneco
    sceneco:
      scene_tokens: patch
      heads: 4
      mask_text_token: true
      query_position: root         # as the demo's SceneAdapt, so the rows differ in training, not in the layer
    scene_text: true
    vit:
      width: 128
      depth: 2
      heads: 4
      patch_size: 6
      grid_size: 24
      pos_encoding: metric
    grid_extent: ${data.init_args.grid_extent}
    prior_loss: false
    text_drop: 0.1
    scene_drop: 0.1
    optim:
      lr: 4.0e-4
      warmup_steps: 50
      decay: cosine
    # a triplet model samples D(∅,S) + w_t (D(T,S) − D(∅,S)): its trained condition (w_s unused)
    sampling:
      steps: 20
      w_t: 2.5
      guidance_interval: [0.0, 100.0]
data:
  class_path: sceneadapt.datamodules.SceneAdaptDataModule
  init_args:
    grid_extent: [-3.2, 3.2, 0.0, 2.0, -3.0, 3.8]   # the demo Stage 2's local grid
    root: data/world
    captions: actions              # the scene clips' template captions of the actions placed in them
    scene_batch_size: 16
    prior_batch_size: 2            # the prior stream is unused without the prior loss
    num_workers: 0
    text_encoder: minilm
    max_frames: 120
    clip_frames: 120
    split_by: auto
    mirror_prob: 0.5
    clip_stride: 60
trainer:
  max_steps: 1000
  gradient_clip_val: 1.0
  val_check_interval: 500
  check_val_every_n_epoch: null
  limit_val_batches: 2
  log_every_n_steps: 25
  default_root_dir: runs/demo/baseline_sceneco_triplets
  enable_model_summary: false
