"""The engines that run a loaded controller (CONTRACT §3, docs/engines.md): `steps` (one sample's step
function), `native` (the step in a C loop), `fused` (CasADi mapaccum chunks), `simulator` (`simulate`, the
loop engine and the dispatch to the others, result files).
"""
