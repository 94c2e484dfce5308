"""The catheter's mechanics under its documented import path: a thin re-export of
:mod:`cflab.sim.mechanics` (``from cflab.sim.catheter import cantilever_shape`` keeps working).
"""

from cflab.sim.mechanics import (
                                 ContactFace,
                                 ContactResult,
                                 ContactState,
                                 RodContactSolver,
                                 cantilever_shape,
)

__all__ = ["ContactFace", "ContactResult", "ContactState", "RodContactSolver", "cantilever_shape"]
