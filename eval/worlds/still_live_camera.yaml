# The still orchard of DragonFruitPick-v1 (rigid cladodes, calm air, strict contact, the default mix)
# seen by the live camera: the 177-element observation proposal_living8 was trained on, so it can run
# where issue 15's proposal_ppo8 was judged (its "no loss on the still default mix" check)
detection: live
