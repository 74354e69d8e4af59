"""Code generation: `codegen.render_artifacts` turns a design into CasADi functions, one C file, its header
and manifest.json (CONTRACT §3).
"""
