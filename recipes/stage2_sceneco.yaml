# Stage 2: SceneCo + voxel ViT on the frozen Stage 0 + Stage 1 model (paper §"Stage 2", Supplementary 8.C):
# scene-motion inbetweening (TRUMANS, 15 fps, 196-frame clips, s_k = 20) plus the text-motion prior loss
# (HumanML3D, null scene, 10% text dropout), 10% null scene on scene batches, ViT 512-d / 4 layers /
# 4 heads / patch 6 on a 24³ grid (64 patches), LayerNorm on queries and keys/values, gradient clipping,
# AdamW 1e-4, 200k steps.
# Required: --model.init_args.base_ckpt=... --model.init_args.adapters=... --data.init_args.root=/path/holding/humanml3d_and_trumans
seed_everything: 10
model:
  class_path: sceneadapt.stages.SceneAware
  init_args:
    # base_ckpt: runs/stage0/checkpoints/last.ckpt                  (required)
    # adapters: runs/stage1_cakey/checkpoints/adapters-last.safetensors
    sceneco:
      scene_tokens: patch
      heads: 4
      mask_text_token: true
    vit:
      width: 512
      depth: 4
      heads: 4
      patch_size: 6
      grid_size: 24
    grid_extent: ${data.init_args.grid_extent}   # the local grid's canonical box: the data's (docs/scene.md)
    keyframe_stride: 20
    prior_loss: true
    prior_weight: 1.0
    text_drop: 0.1
    scene_drop: 0.1
    optim:
      lr: 1.0e-4
data:
  class_path: sceneadapt.datamodules.SceneAdaptDataModule
  init_args:
    # x, y, z in metres around the frame-0 pelvis, facing +z: holds >= 95% of the scene clips' and the
    # evaluation clips' pelvis positions (benchmarks/RESULTS.md, "Embedded world: rooms, detours, collisions
    # and local grid coverage")
    grid_extent: [-4.4, 4.4, 0.0, 2.4, -4.0, 4.8]
    scene_batch_size: 64
    prior_batch_size: 64
    num_workers: 8
    text_encoder: minilm
    # scene clips split by room (held-out val/test rooms, the evaluation set's start poses in the test
    # rooms) from 10 rooms on, else by sequence (docs/scene.md, "Splits and augmentation")
    split_by: auto
    # probability of a training scene clip served mirrored, motion and grid together (0 = off); the clips'
    # window stride is clip_stride (default clip_frames; smaller = overlapping windows)
    mirror_prob: 0.0
trainer:
  max_steps: 200000
  gradient_clip_val: 1.0
  val_check_interval: 5000
  check_val_every_n_epoch: null
  limit_val_batches: 20
  log_every_n_steps: 100
  default_root_dir: runs/stage2_sceneco
