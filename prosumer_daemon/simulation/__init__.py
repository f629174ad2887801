"""The virtual testbed (above ``runtime``): the digital twin (``twin``), shipped reference inputs
(``reference_data``), scenarios, the closed loop that runs the production cycle against the twin
(``testbed``, ``plant_link``), the experiments (``experiment``, ``flex_experiment``), KPIs and
figures, and the DSO emulators (``dso_emulator``, ``dso_folder``). Never used by the daemon."""
