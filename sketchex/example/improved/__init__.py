"""The default method: the visible outline (``outline``) fitted along the stroke (``fitting``),
its region mapped without folds (``planar``), every vertex carried at its depth, what turns
over mended (``repair`` + its kernels; ``untangle`` + its kernels as the last resort), refit
rounds; ``method`` runs them (:class:`method.ImprovedMethod`)."""
