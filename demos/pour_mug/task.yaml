task: pour_mug
kind: pour
source_category: mug
target_category: bowl
fps: 15.0
hand: right
description: grasp a mug at its handle from the side, pour into a bowl (synthetic)
generated_by: vil-app synth-demo --task pour_mug --out demos/pour_mug --seed 0 --no-rrd
