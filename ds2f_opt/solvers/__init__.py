"""Estimation methods, one module each: ``svd`` (the paper), ``convex`` (CVXPY), ``fit``.

Each module exposes ``solve(problem, **options) -> Estimate`` and is imported lazily by
:func:`ds2f_opt.estimate` (so that ``import ds2f_opt`` does not import cvxpy).
"""
