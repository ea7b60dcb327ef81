# Stage 2 with SceneCo also updating the text token (no text mask; Fig. "Effect of Prior Preserving Designs").
model:
  init_args:
    sceneco:
      mask_text_token: false
trainer:
  default_root_dir: runs/ablations/sceneco_no_text_mask
