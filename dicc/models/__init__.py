"""The networks and their registry: ``build_model(name, max_disp=..., **options)``.

One file per stage of the paper (``features``, ``matching``, ``projection``, ``refine``), one per
model (``dicc_net``, ``baseline3d``, ``regression``, ``ssd``, ``sgbm``), their shared pipeline
(``stereo``) and the registry. This room imports nothing of dicc above ``dicc.errors``.
"""
