task: pour_bottle
kind: pour
source_category: bottle
target_category: bowl
fps: 15.0
hand: right
description: grasp a bottle at its body, pour into a bowl (synthetic)
generated_by: vil-app synth-demo --task pour_bottle --out demos/pour_bottle --seed 0 --no-rrd
