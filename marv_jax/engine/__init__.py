"""From a campaign to rows in the store: the samplers and dispersion ranges (``sampling``), the
plant (dispersed path → leaf, in SI, once), the one ``vmap`` and its sharding, the sweep, the
chunk parts, merge (``campaign``), the compilation cache (``cache``) and the Dask runner
(``cluster``)."""
