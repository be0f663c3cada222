# The living orchard with the camera of DragonFruitPick-v1 as shipped (detections once, at reset):
# the 171-element observation issue 15's proposal_ppo8 was trained on, so it can run here
preset: living
detection: reset
