#!/usr/bin/env python3
"""Interleaved A/B of renderer builds on this machine's adapter, robust to a host whose speed
drifts (on the shared 2-core development machine criterion medians taken moments apart differ
by a third).

    cargo build -p m7-render --release --example fps && cp target/release/examples/fps /tmp/fps_a
    ... change the shader, rebuild, cp to /tmp/fps_b ...
    ROUNDS=5 python3 python/ab_render.py /tmp/fps_a /tmp/fps_b [LP_NATIVE_VECTOR_WIDTH=128 /tmp/fps_b]

Each argument is a binary of `crates/render/examples/fps.rs`, optionally preceded by VAR=value
environment settings. Rounds alternate the builds; each measures the process CPU time (user +
sys, all of lavapipe's threads) of 110 minus 10 `down` frames, so start-up is excluded, and
reports the median over rounds with the wall median the example prints.
"""
import subprocess, sys, os, statistics, resource
rounds=int(os.environ.get('ROUNDS','4'))
specs=sys.argv[1:]
def cpu(env, binary, n):
    e=dict(os.environ); e.update(env)
    before=resource.getrusage(resource.RUSAGE_CHILDREN)
    p=subprocess.run([binary,str(n),'down'],env=e,capture_output=True,text=True)
    after=resource.getrusage(resource.RUSAGE_CHILDREN)
    if 'down:' not in p.stdout: raise SystemExit(f'{binary} failed: {p.stderr[-500:]}')
    wall=float(p.stdout.split('median')[1].split()[0])
    return (after.ru_utime-before.ru_utime)+(after.ru_stime-before.ru_stime), wall
res={s:[] for s in specs}; walls={s:[] for s in specs}
for r in range(rounds):
    for s in specs:
        parts=s.split(); env=dict(p.split('=',1) for p in parts[:-1]); b=parts[-1]
        a,_=cpu(env,b,10); c,w=cpu(env,b,110)
        res[s].append((c-a)/100*1000); walls[s].append(w)
for s in specs:
    print(f"{s}: CPU/frame median {statistics.median(res[s]):.1f} ms {['%.1f'%x for x in res[s]]}; wall median-of-medians {statistics.median(walls[s]):.1f} ms")
