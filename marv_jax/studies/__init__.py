"""Studies that drive the engine: compare, Sobol' and DGSM sensitivity, worst case, rare events,
step-size convergence, linear margins and the named cases. The top floor below ``cli``."""
