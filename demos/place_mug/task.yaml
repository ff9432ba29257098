task: place_mug
kind: place
source_category: mug
target_category: container
fps: 15.0
hand: right
description: grasp a mug at its rim from the top, place it upright in a container (synthetic)
generated_by: vil-app synth-demo --task place_mug --out demos/place_mug --seed 0 --no-rrd
