"""The cost terms of the view-path NLP, one object per term (``base.Term``): the
uncertainty with known (``known_poses``) or estimated (``estimated_poses``) future poses,
the path length and the obstacles (``path``), the turning term (``turning``); the
visibility model (``visibility``) that the uncertainty terms weigh each view with."""
