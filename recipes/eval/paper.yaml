# The paper's protocol on the real data (docs/facts.md §5.2): 20 replications x 1000 samples,
# 50 DDIM steps, w_t 2.5, w_s in {0, 0.3, 0.5, 1, 2}, R-precision in batches of 32, Diversity 300
# pairs, mean ± 1.96·std/√20. The evaluation set is the paper's construction (3K HumanML3D test
# captions x TRUMANS start poses with the top-10% clearance, Supplementary §1).
# Paths are placeholders: override them on the command line or copy this file.
#   sceneadapt evaluate -c recipes/eval/paper.yaml
data:
  humanml3d: /path/to/HumanML3D
  trumans: /path/to/TRUMANS
evalset:
  path: runs/paper/evalset.json
  num: 3000
  seed: 0
  split: test
evaluator:                          # the released T2M evaluator (paper-comparable numbers)
  kind: t2m
  path: /path/to/t2m_evaluator      # finest.tar, t2m_mean.npy, t2m_std.npy, glove/ (see metrics/evaluator/t2m.py)
  # or: a ContrastiveEvaluator checkpoint trained with recipes/evaluator.yaml:
  # kind: contrastive
  # path: runs/evaluator/checkpoints/last.ckpt
stage0: runs/stage0/checkpoints/last.ckpt
sampling:
  sampler: ddim                     # the paper's protocol (50 DDIM steps)
  steps: 50
  spacing: uniform                  # evenly spaced, as MDM (unset: the sampler quality table's)
  w_t: 2.5
  batch_size: 64
  precision: auto                   # bf16 only where the CPU/GPU multiplies it natively
w_s: [0.0, 0.3, 0.5, 1.0, 2.0]
protocol:
  replications: 20
  num_samples: 1000
  seed: 0
  diversity_pairs: 300
scene:
  sceneadapt: runs/stage2_sceneco/checkpoints/adapters-last.safetensors
  scene_term: true                  # also D(∅,∅), D(∅,S), D(∅,S′) (another room's grid), no text (docs/sampling.md)
  extra:
    - name: SceneCo single-stage (w/o Stage 1)
      adapters: runs/ablations/sceneco_single_stage/checkpoints/adapters-last.safetensors
      w_s: [0.3]                    # Table 6 compares at w_s = 0.3
      optional: true
    # Table 1's feed-forward baselines trained on text-scene-motion triplets (docs/baselines.md); sampled with
    # text guidance over text + scene, so no w_s
    - name: MDM + ControlNet (triplets)   # sceneadapt fit -c recipes/baseline_controlnet.yaml
      adapters: runs/baseline_controlnet/checkpoints/adapters-last.safetensors
      role: triplet_controlnet
      optional: true
    - name: MDM + SceneCo (triplets)      # sceneadapt fit -c recipes/baseline_sceneco_triplets.yaml
      adapters: runs/baseline_sceneco_triplets/checkpoints/adapters-last.safetensors
      role: triplet_sceneco
      optional: true
inbetween:
  keyframe_stride: 20
  imputation: true
  lora: runs/stage1_lora/checkpoints/adapters-last.safetensors
  cakey: runs/stage1_cakey/checkpoints/adapters-last.safetensors
  condmdi:                          # Table 3's CondMDI: the whole MDM fine-tuned with keyframe input channels
    path: runs/stage1_condmdi/checkpoints/last.ckpt   # sceneadapt fit -c recipes/stage1_condmdi.yaml
    optional: true                  # absent (not trained): the row is left out with a note
  extra:
    - {name: w/o time embedding, adapters: runs/ablations/cakey_no_time/checkpoints/adapters-last.safetensors, optional: true}
    - {name: w/o adaptivity, adapters: runs/ablations/cakey_not_adaptive/checkpoints/adapters-last.safetensors, optional: true}
    - {name: w/o sparse modulation, adapters: runs/ablations/cakey_dense/checkpoints/adapters-last.safetensors, optional: true}
dno:                                # Table 1's DNO row: noise optimisation on Stage 0 against each entry's room
  enabled: true                     # hundreds of sampling runs per entry: dno.enabled: false leaves the row out
  num_samples: 1000                 # every entry of a replication
  iterations: 500                   # the public DNO code's defaults: Adam, lr 0.05, 50 warm-up steps, cosine decay
  lr: 0.05
  warm_up: 50
  ddim_steps: 10
  decorrelation_weight: 1000.0
  margin: 0.0
scene_inbetween:                    # Table 4 at Stage 2's stride (recipes/stage2_sceneco.yaml)
  keyframe_stride: 20
  split: test
  w_s: 1.0
out: runs/paper/report
save_joints: false
