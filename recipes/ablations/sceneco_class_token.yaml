# SceneCo attends to the voxel ViT's class token only, not its patch tokens (Table 5).
model:
  init_args:
    sceneco:
      scene_tokens: class
trainer:
  default_root_dir: runs/ablations/sceneco_class_token
