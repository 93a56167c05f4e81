"""The model layer: the paper's equations and the body, one concept a module, pure functions of arrays.

:mod:`.body` (the MJCF of the 7-link body), :mod:`.muscles` (eqs. 1-3), :mod:`.oscillators` (eqs. 4, 6,
7), :mod:`.controller` (eq. 5), :mod:`.reference` (Winter's walking as the desired joint angles),
:mod:`.contact` (the spring-damper ground), :mod:`.planar` (the planar tree's rigid-body dynamics in
closed form), :mod:`.delays`, :mod:`.push`, :mod:`.outcome`; :mod:`.state` holds the parameter and
state pytrees, :mod:`.walker` builds the compiled model, and :mod:`.step` composes the stages into one
simulation step. Knows nothing of batches, files or plots.
"""
