# CaKey ablation: w/o adaptivity: a is not an input of the modulator (Supp. Table 7 row 4). An overlay composed after a Stage 1 recipe:
#   sceneadapt fit -c recipes/demo/stage1_cakey.yaml -c recipes/ablations/cakey_not_adaptive.yaml
model:
  init_args:
    cakey:
      adaptive: false
trainer:
  default_root_dir: runs/ablations/cakey_not_adaptive
