# Stage 0: MDM on HumanML3D text-motion pairs (paper "Motion Diffusion Model", Supplementary 8.A).
# MDM's hyperparameters (docs/facts.md §2.1): latent 512, 8 layers, 4 heads, FF 1024, dropout 0.1,
# cond_mask_prob 0.1, AdamW lr 1e-4, batch 64, 600k steps, cosine schedule T=1000, x0 prediction;
# global-root features (CondMDI abs_3d) with L_joints (λ=1) and L_vel (λ=100).
# Required: --data.init_args.root=/path/to/HumanML3D
seed_everything: 10
model:
  class_path: sceneadapt.stages.TextToMotion
  init_args:
    text_encoder: ${data.init_args.text_encoder}
    backbone:
      latent_dim: 512
      num_layers: 8
      num_heads: 4
      ff_size: 1024
      dropout: 0.1
      cond_mask_prob: 0.1
    diffusion:
      steps: 1000
      noise_schedule: cosine
    abs_root: ${data.init_args.abs_root}
    mask_frames: true
    losses:
      lambda_joints: 1.0
      lambda_vel: 100.0
    optim:
      lr: 1.0e-4
      weight_decay: 0.0
    sampling:
      w_t: 2.5
      steps: 50
data:
  class_path: sceneadapt.datamodules.HumanML3DDataModule
  init_args:
    # root: /path/to/HumanML3D   (required: pass --data.init_args.root=...)
    batch_size: 64
    num_workers: 8
    abs_root: true
    text_encoder: minilm   # or clip:/path/to/clip-vit-base-patch32 for MDM's CLIP ViT-B/32
trainer:
  max_steps: 600000
  val_check_interval: 5000
  check_val_every_n_epoch: null
  limit_val_batches: 20
  log_every_n_steps: 100
  default_root_dir: runs/stage0
  callbacks:
    - class_path: lightning.pytorch.callbacks.EMAWeightAveraging
      init_args:
        decay: 0.9999
