"""Identification: CANFIS training, the NARX regressors, the estimator and the model file.

* :mod:`.jacobians` -- design matrices and Jacobians of the CANFIS map (training only);
* :mod:`.partition` -- the initial grid of membership functions and the width floor;
* :mod:`.training` -- least squares + Levenberg-Marquardt (prediction focus), shrinkage, GCV;
* :mod:`.simfocus` -- output-error Levenberg-Marquardt (simulation focus);
* :mod:`.regressors` -- presets, structures and training matrices;
* :mod:`.freerun` -- free runs of a model over a record;
* :mod:`.mfs_default` -- membership functions per term (default partition, user counts);
* :mod:`.identify` -- the train and evaluate jobs;
* :mod:`.estimator` -- :class:`~.estimator.CanfisRegressor`, a scikit-learn estimator;
* :mod:`.modelfile` -- versioned JSON model files.

The model maths that ships in an FMU is :mod:`ebs_surrogate.runtime`.
"""
