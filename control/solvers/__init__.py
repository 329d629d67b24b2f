"""The TPIK solvers: iCAT (the seed's regularised task-priority inverse), the hierarchical QP
(qpsolvers + PIQP), the damped pseudo-inverse and the compiled kernels. They import no task."""
