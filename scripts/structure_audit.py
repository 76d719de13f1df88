"""The house as a newcomer reads it (issue 21): functions over 50 lines, `dict | Config`
signatures, `cfg["..."]` reads, import cycles (function-level imports included) and floors
(the longest chain of module imports), over `mmbench/`. Run from the repository root:
    python scripts/structure_audit.py [-v]   (-v: every module and what it imports)
"""
import ast, pathlib, re, sys, collections
root = pathlib.Path("mmbench")
long, sigs, reads = [], 0, 0
imports = collections.defaultdict(set)
mods = {}
for p in sorted(root.rglob("*.py")):
    mod = ".".join(p.with_suffix("").parts)
    if mod.endswith(".__init__"): mod = mod[: -len(".__init__")]
    mods[mod] = p
for mod, p in mods.items():
    src = p.read_text(); tree = ast.parse(src)
    pkg = mod if p.name == "__init__.py" else mod.rsplit(".", 1)[0]
    for n in ast.walk(tree):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
            ln = n.end_lineno - n.lineno + 1
            if ln > 50: long.append((ln, f"{p}:{n.lineno} {n.name}"))
        if isinstance(n, ast.ImportFrom):
            if n.level:
                base = pkg.split(".")
                base = base[: len(base) - (n.level - 1)]
                target = ".".join(base + ([n.module] if n.module else []))
            else:
                target = n.module or ""
            if target.startswith("mmbench"):
                names = [target + "." + a.name for a in n.names]
                hit = [t for t in names if t in mods] or [target]
                for t in hit: imports[mod].add(t)
        if isinstance(n, ast.Import):
            for a in n.names:
                if a.name.startswith("mmbench"): imports[mod].add(a.name)
    sigs += len(re.findall(r"dict\s*\|\s*Config|Config\s*\|\s*dict", src))
    reads += len(re.findall(r"cfg\[\"\w+\"\]\[\"", src))
long.sort(reverse=True)
print("functions over 50 lines:", len(long))
for l in long: print("  ", *l)
print("dict|Config occurrences:", sigs, " cfg[..][..] reads:", reads)
# cycles via Tarjan
graph = {m: {t for t in imports[m] if t in mods and t != m} for m in mods}
idx, low, st, on, out, c = {}, {}, [], set(), [], [0]
sys.setrecursionlimit(10000)
def sc(v):
    idx[v] = low[v] = c[0]; c[0] += 1; st.append(v); on.add(v)
    for w in graph[v]:
        if w not in idx: sc(w); low[v] = min(low[v], low[w])
        elif w in on: low[v] = min(low[v], idx[w])
    if low[v] == idx[v]:
        comp = []
        while True:
            w = st.pop(); on.discard(w); comp.append(w)
            if w == v: break
        out.append(comp)
for v in graph:
    if v not in idx: sc(v)
cyc = [c for c in out if len(c) > 1]
print("cycles:", cyc)
if "-v" in sys.argv:
    for m in sorted(graph): print(m, "->", sorted(graph[m]))
# floors: longest import chain on the condensation (a cycle is one node)
comp_of = {m: i for i, c in enumerate(out) for m in c}
cg = collections.defaultdict(set)
for m, ts in graph.items():
    for t in ts:
        if comp_of[m] != comp_of[t]: cg[comp_of[m]].add(comp_of[t])
memo = {}
def floor(c):
    if c not in memo: memo[c] = 1 + max((floor(d) for d in cg[c]), default=0)
    return memo[c]
print("floors:", max(floor(c) for c in range(len(out))))
allsrc = "".join(p.read_text() for p in mods.values())
print("Config-or-dict signatures:", len(re.findall(r"dict\[str, Any\] \| Config|Config \| dict", allsrc)))
print("cfg[...] reads (any depth):", len(re.findall(r"\bcfg\[\"", allsrc)))
print("as_config calls:", allsrc.count("as_config("))
