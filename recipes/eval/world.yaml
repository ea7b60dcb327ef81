# A world check, no training needed: real HumanML3D-layout test motion placed at the evaluation set's
# start poses in the TRUMANS-layout scenes, scored for collisions (CFR / MMP / JCR) and for how much of
# it the local scene grid holds. A world whose real motion collides on 25-40% of its frames is one that
# can measure scene-awareness (MDM collides on ~30% in TRUMANS rooms, the paper's Table 1).
#   sceneadapt synth data/world --size full && sceneadapt evaluate -c recipes/eval/world.yaml
data:
  world: data/world
evalset:
  path: runs/world-check/evalset.json   # built here when missing
  num: 256
  seed: 0
  split: test
protocol:
  replications: 4
  num_samples: 64
  seed: 0
  max_frames: 120                       # the demo recipes' window; the paper's is 196
out: runs/world-check
