#!/usr/bin/env python3
# Usage, from the repository root: python3 .ci/crate-graph.py
"""Which workspace crate imports which (normal dependencies), from cargo metadata."""
import json, subprocess, sys
m = json.loads(subprocess.check_output(['cargo', 'metadata', '--format-version', '1', '--no-deps', '--offline'], cwd=sys.argv[1] if len(sys.argv) > 1 else '.'))
names = {p['name'] for p in m['packages']}
for p in sorted(m['packages'], key=lambda p: p['manifest_path']):
    deps = sorted(d['name'] for d in p['dependencies'] if d['name'] in names and d.get('kind') is None)
    print(f"{p['name']:<16} -> {', '.join(deps) if deps else '(none)'}")
