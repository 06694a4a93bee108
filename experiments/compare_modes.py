"""Compares an embedded run with a 1-actor cluster run of the same seed and config, step by
step: every step's outcome (embedded `metrics.csv` against the actor's `actors/actor-0.csv`)
and every update's loss (embedded `metrics.csv` against the learner's `metrics.csv`).
Prints how many were compared and the first difference, if any (NOTES round 12).

    python3 experiments/compare_modes.py EMBEDDED_RUN_DIR CLUSTER_RUN_DIR
"""
import csv,sys
e=sys.argv[1]; c=sys.argv[2]
E=list(csv.DictReader(open(e+'/metrics.csv')))
A=list(csv.DictReader(open(c+'/actors/actor-0.csv')))
L=list(csv.DictReader(open(c+'/metrics.csv')))
f=lambda v:{'true':'1','false':'0'}.get(v,v)
se=[(r['episode'],r['step'],r['reward'],f(r['explored']),r['end'],f(r['grasp_success']),r['reward_cause'],r['acted_on']) for r in E]
sa=[(r['episode'],r['episode_step'],r['reward'],f(r['explored']),r['end'],f(r['grasp_success']),r['reward_cause'],r['acted_on']) for r in A]
n=min(len(se),len(sa))
first=next((i for i in range(n) if se[i]!=sa[i]),None)
print('steps compared',n,'first difference',first)
le=[r['loss'] for r in E if r['loss']]; ll=[r['loss'] for r in L]
m=min(len(le),len(ll))
fl=next((i for i in range(m) if le[i]!=ll[i]),None)
print('updates compared',m,'first loss difference',fl)
if fl is not None: print(le[fl:fl+3], ll[fl:fl+3])
