"""Every grasp's seed: derived from the campaign seed, the object's name and the grasp."""

from graspilc import seeds


def test_seeds_come_from_the_object_name():
    # The stored derivation: changing it changes every campaign's numbers.
    assert seeds.object_key("ball") == 0x91D44A3F2608DEE9
    assert seeds.trial_seed(0, seeds.object_key("ball"), 0, 0) == 3983733812
    assert seeds.object_key("spool") != seeds.object_key("ball")
