# Stage 2 without the text-motion prior loss (Fig. "Effect of Prior Preserving Designs").
model:
  init_args:
    prior_loss: false
trainer:
  default_root_dir: runs/ablations/sceneco_no_prior_loss
