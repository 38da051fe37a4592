"""Profile-likelihood identifiability of the model parameters for measurement designs.

* :mod:`~hemolib.identifiability.likelihood`: designs, the emulated model of a
  design, the weighted least-squares :class:`Problem` (-LL = J/2 in the PCE
  coordinates theta');
* :mod:`~hemolib.identifiability.optimize`: multistart MLE (:func:`fit_mle`)
  and the compiled bounded Levenberg-Marquardt of the profiles (:func:`refine`);
* :mod:`~hemolib.identifiability.profiles`: robust profiles
  (:func:`profile_problem`, :func:`profile`) and intervals from each profile's
  own minimum, built on the path repair of :mod:`~hemolib.identifiability.paths`;
* :mod:`~hemolib.identifiability.quality`: jumps and the independent re-fit
  check (:func:`check_profile`);
* :mod:`~hemolib.identifiability.study`: every design and subset of a data set
  (:func:`run_study`), summaries and files.

The 95 % interval is {theta_i : PL(theta_i) - min PL <= chi2_1(0.95)/2}; a
parameter is identifiable when both ends lie inside the profiled range,
practically non-identifiable with one, non-identifiable with none.
"""

from .likelihood import (DESIGNS, EmulatedDesign, Problem, block_weights, design_outputs,
                         make_problem)
from .optimize import LM_CONVERGED, LM_MAX_ITERATIONS, Fit, fit_mle, jacobian_rank, refine
from .profiles import (CLASSES, RANGES, THRESHOLD, Interval, ProblemProfiles, Profile,
                       ProfileOptions, interval_from_path, profile, profile_problem, profile_range,
                       restrict_profile)
from .quality import ProfileCheck, check_profile, find_jumps
from .study import (SUBSETS, StudyResult, check_studies, default_datasets, load_studies, profile_datasets,
                    rank_warning, read_meta, run_studies, run_study, save_studies, study_window,
                    summary_rows, test_data, warn_rank)

__all__ = [
    "CLASSES", "DESIGNS", "EmulatedDesign", "Fit", "Interval", "LM_CONVERGED", "LM_MAX_ITERATIONS",
    "Problem", "ProblemProfiles", "Profile", "ProfileCheck", "ProfileOptions", "RANGES", "SUBSETS",
    "StudyResult", "THRESHOLD", "block_weights", "check_profile", "check_studies",
    "default_datasets",
    "design_outputs", "find_jumps", "fit_mle", "interval_from_path", "jacobian_rank",
    "load_studies", "make_problem", "profile", "profile_datasets", "profile_problem",
    "profile_range", "rank_warning", "read_meta", "refine", "restrict_profile", "run_studies",
    "run_study", "save_studies", "study_window", "summary_rows", "test_data", "warn_rank",
]
