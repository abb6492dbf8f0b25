"""The paper's method taken literally (METHOD.md section 2), the baseline: contour points moved
along their normal lines (``fitting``), two-step ARAP per side, the interior by mass-springs
(``interior``); ``method`` runs them (:class:`method.PaperMethod`)."""
