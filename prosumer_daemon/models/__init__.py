"""Asset physics as pure functions over the frozen parameter dataclasses (the paper's equations)."""
