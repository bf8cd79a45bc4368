#!/usr/bin/env python3
# Usage, from the repository root: N=15 python3 .ci/fnlen.py . services/processes launcher bus-schema
"""Longest Rust functions in a tree (brace matching from each `fn` line; rough)."""
import re, sys, os
root = sys.argv[1] if len(sys.argv) > 1 else '.'
dirs = sys.argv[2:] or ['.']
res = []
for d in dirs:
    for dp, dn, fn in os.walk(os.path.join(root, d)):
        if 'target' in dp.split(os.sep): continue
        for f in fn:
            if not f.endswith('.rs'): continue
            p = os.path.join(dp, f)
            lines = open(p).read().split('\n')
            i = 0
            while i < len(lines):
                m = re.match(r'\s*(pub(\([^)]*\))?\s+)?(async\s+)?fn\s+(\w+)', lines[i])
                if m:
                    depth = 0; started = False; j = i
                    while j < len(lines):
                        l = re.sub(r'"([^"\\]|\\.)*"', '""', lines[j])
                        l = re.sub(r"'.'", "''", l)
                        l = l.split('//')[0]
                        for c in l:
                            if c == '{': depth += 1; started = True
                            elif c == '}': depth -= 1
                        if started and depth <= 0: break
                        if not started and l.rstrip().endswith(';'): break
                        j += 1
                    if started: res.append((j - i + 1, os.path.relpath(p, root), i + 1, m.group(4)))
                i += 1
res.sort(reverse=True)
for r in res[:int(os.environ.get('N', 15))]:
    print(f"{r[0]:5d}  {r[1]}:{r[2]}  {r[3]}")
