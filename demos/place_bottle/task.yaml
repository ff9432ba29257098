task: place_bottle
kind: place
source_category: bottle
target_category: container
fps: 15.0
hand: right
description: grasp a bottle at its neck, place it upright in a container (synthetic)
generated_by: vil-app synth-demo --task place_bottle --out demos/place_bottle --seed 0 --no-rrd
