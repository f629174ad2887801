"""Plain data shared by every layer: parameters, signals, time grid, plans. No IO."""
