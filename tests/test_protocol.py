from controlkit.compare.protocol import REPORT_SEEDS, REPORT_SEEDS_20, TUNING_SEEDS, held_out


def test_report_seeds_are_disjoint_from_the_tuning_seeds():
    assert not set(REPORT_SEEDS_20) & set(TUNING_SEEDS) and set(REPORT_SEEDS) <= set(REPORT_SEEDS_20)
    assert len(REPORT_SEEDS) == 10 and len(TUNING_SEEDS) == 10
    assert held_out(REPORT_SEEDS) and not held_out([100, 3]) and held_out([10, 11])
