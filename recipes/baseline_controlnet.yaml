# Table 1 baseline "MDM + ControlNet", feed-forward, trained on text-scene-motion triplets, at Stage 2's size
# (recipes/stage2_sceneco.yaml): the frozen Stage 0 with a trainable copy of its blocks (copied from Stage 0,
# each block's output through a zero-initialised projection; the scene's patch tokens enter through a
# zero-initialised cross-attention: src/sceneadapt/adapters/controlnet.py). No Stage 1, no prior loss.
# The paper trains it on HUMANISE, which this toolkit does not read: the triplets here are a TRUMANS-layout
# folder whose trumans/actions.json records the actions placed in it, as the embedded world writes it
# (docs/data.md, "Text–scene–motion triplets").
# Required: --model.init_args.base_ckpt=... --data.init_args.root=/path/holding/humanml3d_and_trumans
seed_everything: 13
model:
  class_path: sceneadapt.stages.SceneAware
  init_args:
    # base_ckpt: runs/stage0/checkpoints/last.ckpt                  (required)
    adapters: null
    adapter: controlnet
    controlnet:
      heads: 4
    scene_text: true
    vit:
      width: 512
      depth: 4
      heads: 4
      patch_size: 6
      grid_size: 24
    grid_extent: ${data.init_args.grid_extent}
    prior_loss: false
    text_drop: 0.1
    scene_drop: 0.1
    optim:
      lr: 1.0e-4
data:
  class_path: sceneadapt.datamodules.SceneAdaptDataModule
  init_args:
    grid_extent: [-4.4, 4.4, 0.0, 2.4, -4.0, 4.8]   # Stage 2's local grid
    captions: actions
    scene_batch_size: 64
    prior_batch_size: 2            # the prior stream is unused without the prior loss
    num_workers: 8
    text_encoder: minilm
    split_by: auto
trainer:
  max_steps: 200000
  gradient_clip_val: 1.0
  val_check_interval: 5000
  check_val_every_n_epoch: null
  limit_val_batches: 20
  log_every_n_steps: 100
  default_root_dir: runs/baseline_controlnet
