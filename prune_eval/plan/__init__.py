"""Motion planning: our vectorized RRT-Connect (``rrtc``), OMPL's RRT-Connect on the same checker
(``ompl_rrtc``), shortcutting and time parameterization (``smooth``), and the shared result type
(``result``).
"""
