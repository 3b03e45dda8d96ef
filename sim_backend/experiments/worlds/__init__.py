"""World files (``[sim]``, ``[world]``) of the experiments that differ from sim_backend/scenarios (see each header)."""
