"""Reading the store, never running the engine: statistics (``stats``), the report
(``report``), the envelope gate (``check``) and the worlds table (``worlds``). Imports the store,
the scenario schema and ``model.columns`` only (tests/test_layout.py checks it)."""
