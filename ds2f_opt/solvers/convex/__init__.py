"""``method="convex"``: the balance equations as a group-sparse convex program (DESIGN.md §5).

Unknowns: the folded internal forces ``G^0 .. G^{n-2}`` (N; ``G^{-1} = -W`` before the first
node, ``G^{n-1} = 0`` beyond the last) and a couple slack ``s_i`` per piece (N·m).  The
balance of piece ``i`` (DESIGN.md §4, the paper's torque balance ``e^i × G^i = g^i`` of an
undisturbed piece, gravity folded) is written with the force at the piece's centre and
row-normalised by ``ℓ_i``::

    r_i = [ e^i × (G^{i-1} + G^i)/2 + s_i - g^i ] / ℓ_i                                  (N)

    minimise  Σ_i |r_i|²  +  Σ_i λ_i |G^{i-1} - G^i|  +  Σ_i μ_i |s_i| / ℓ_i

with ``|.|`` the Euclidean norm (``penalty="group"``: a group fused lasso, an SOCP) or the
1-norm (``penalty="l1"``: a QP).  Contacts are the pieces with a nonzero jump or slack; the end
jumps ``-W - G^0`` and ``G^{n-2}`` are the end pieces' forces, so clamped and free ends need no
special case, and the pieces of ``clamps=`` are not penalised.  Positions only, the couples are
the elastic model's at a solved twist angle per joint, and a contact force exerting no couple
about the tangent, only the clamp pieces' slacks may have a tangential component
(``axial_couples``).  ``λ`` and ``μ`` follow from the rows' noise level (:mod:`.noise`); the
lasso's support is reweighted, refitted without penalty and cleaned up (:mod:`.pipeline`).

Modules: :mod:`.system` (the rows), :mod:`.noise` (σ, λ, μ), :mod:`.backends` (CVXPY, direct
Clarabel), :mod:`.refit` (least squares on a support, with the twist), :mod:`.cleanup` (greedy
support clean-up), :mod:`.pipeline` (:func:`solve`), :mod:`.method` (the declared options,
``METHOD``), :mod:`.stream` (:class:`ConvexEstimator`).  The measured reasons for the design
are in docs/method.md, "Implementation history: convex method".

Options (``METHOD.describe()`` lists their defaults and admissible values): ``penalty``,
``solver``, ``solver_options``, ``backend`` (the program); ``lam``, ``mu``, ``torque_noise``,
``alpha`` (its weights); ``reweight``, ``refit``, ``cleanup``, ``support_tol`` (the
pipeline); ``position`` (the paper's point/torque modes); ``twist_method`` and
``axial_couples`` (positions only); ``smooth``, ``smooth_weight`` (noisy nodes, with
``noise=``).
"""

from __future__ import annotations

from .method import METHOD
from .pipeline import solve
from .stream import ConvexEstimator

__all__ = ["METHOD", "ConvexEstimator", "solve"]
