# CaKey ablation: linear modulator instead of the MLP (Supp. Table 7 row 5). An overlay composed after a Stage 1 recipe:
#   sceneadapt fit -c recipes/demo/stage1_cakey.yaml -c recipes/ablations/cakey_linear.yaml
model:
  init_args:
    cakey:
      modulator: linear
trainer:
  default_root_dir: runs/ablations/cakey_linear
