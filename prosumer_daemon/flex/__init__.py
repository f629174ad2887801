"""Flexibility towards the DSO (DESIGN §5): the envelope (``envelope``, exact constant-power
``bands``), the versioned ``messages``, the request lifecycle (``service.FlexService``), the
acceptance policy around the MPC (``agent.FlexAgent``: envelope and joint verification) and the
``pump`` between a ``FlexChannel`` and the service. No IO."""
