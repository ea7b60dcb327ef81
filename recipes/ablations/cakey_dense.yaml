# CaKey ablation: w/o sparse modulation (Table 3; Supp. Table 7 row 2). An overlay composed after a Stage 1 recipe:
#   sceneadapt fit -c recipes/demo/stage1_cakey.yaml -c recipes/ablations/cakey_dense.yaml
model:
  init_args:
    cakey:
      sparse: false
trainer:
  default_root_dir: runs/ablations/cakey_dense
