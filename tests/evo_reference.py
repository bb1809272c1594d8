"""evo as the independent reference for ATE: the tests that compare with it share this."""


def evo_ape(ref_file, est_file, align: bool) -> float:
    """``evo_ape tum ref_file est_file [-a]`` through evo's Python API (translation RMSE, m)."""
    from evo.core import metrics as evo_metrics
    from evo.core import sync
    from evo.tools import file_interface

    tr = file_interface.read_tum_trajectory_file(str(ref_file))
    te = file_interface.read_tum_trajectory_file(str(est_file))
    tr, te = sync.associate_trajectories(tr, te)
    if align:
        te.align(tr, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((tr, te))
    return float(ape.get_statistic(evo_metrics.StatisticsType.rmse))
