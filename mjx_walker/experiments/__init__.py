"""The commands' work, each over the one batched engine: :mod:`.walk`, :mod:`.sweep` (Fig. 5),
:mod:`.bisect` (the boundary search), :mod:`.response` (Fig. 6), :mod:`.calibrate` (CMA-ES search,
``modes``, ``ablate``), :mod:`.bench` and :mod:`.baseline` (the MuJoCo C reference).
"""
