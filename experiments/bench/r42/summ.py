import sys,re,statistics as st
cur=None; data={}
for line in open(sys.argv[1]):
    m=re.match(r'::: round (\d+) runs/bin/fa-ddqn-(\S+)',line)
    if m: cur=(int(m.group(1)),m.group(2)); continue
    if cur is None: continue
    parts=line.rstrip().split()
    if len(parts)<4 or not parts[-1].endswith('%'): continue
    name=line[:100].strip(); mbs=float(parts[-3])
    data.setdefault(cur[1],{}).setdefault(cur[0],{})[name]=mbs
rows={'stream':'gRPC sample (stream, batches of 8, 2 ahead, separate process)',
 'od1':'gRPC sample (on demand, batches of 8, 1 credit ahead, separate process)',
 'od2':'gRPC sample (on demand, batches of 8, 2 credits ahead, separate process)',
 'od1u':'gRPC sample (on demand, batches of 8, 1 credit ahead, separate process, Unix socket)',
 'L1':'learner sampling path (batches of 8, 1 batch ahead, into tensors, separate process)',
 'L2':'learner sampling path (batches of 8, 2 batches ahead, into tensors, separate process)',
 'L1u':'learner sampling path (batches of 8, 1 batch ahead, into tensors, separate process, Unix socket)',
 'streamu':'gRPC sample (stream, batches of 8, 2 ahead, separate process, Unix socket)'}
for b,rounds in data.items():
    print('==',b)
    agg={k:[] for k in rows}; ratio=[]; ratiou=[]; r1=[]; r2=[]; r1u=[]
    for r,d in sorted(rounds.items()):
        vals={k:d.get(v) for k,v in rows.items()}
        for k,v in vals.items():
            if v is not None: agg[k].append(v)
        if vals['L1'] and vals['stream']: ratio.append(vals['L1']/vals['stream'])
        if vals['L1u'] and vals['streamu']: ratiou.append(vals['L1u']/vals['streamu'])
        if vals['L1'] and vals['od1']: r1.append(vals['L1']/vals['od1'])
        if vals['L2'] and vals['od2']: r2.append(vals['L2']/vals['od2'])
        if vals['L1u'] and vals['od1u']: r1u.append(vals['L1u']/vals['od1u'])
        print(r, ' '.join(f"{k}={v:.0f}" for k,v in vals.items() if v), f"L1/stream={ratio[-1]*100:.0f}%" if ratio else '')
    for k,v in agg.items():
        if v: print(f"  {k}: median {st.median(v):.0f} ({min(v):.0f}-{max(v):.0f})")
    if ratio: print(f"  L1/stream: median {st.median(ratio)*100:.0f}% ({min(ratio)*100:.0f}-{max(ratio)*100:.0f}), >=80% in {sum(x>=0.8 for x in ratio)} of {len(ratio)}")
    if ratiou: print(f"  L1u/streamu: median {st.median(ratiou)*100:.0f}% ({min(ratiou)*100:.0f}-{max(ratiou)*100:.0f})")
    for name,r in [('L1/od1',r1),('L2/od2',r2),('L1u/od1u',r1u)]:
        if r: print(f"  {name}: median {st.median(r)*100:.0f}% ({min(r)*100:.0f}-{max(r)*100:.0f}), >=80% in {sum(x>=0.8 for x in r)} of {len(r)}")
