import re,sys
rows={}
rnd=None; who=None
for line in open(sys.argv[1]):
    m=re.match(r'::: round (\d+) of \d+: (fa-ddqn|Reverb)',line)
    if m: rnd=int(m.group(1)); who=m.group(2); continue
    p=line.split()
    if rnd is None or len(p)<3: continue
    name=line[:100].strip() if who=='fa-ddqn' else line[:66].strip()
    try:
        if who=='fa-ddqn':
            if p[-1]=='%' or (p[-1]=='-' and p[-2]=='-'): v=float(p[-3])
            else: continue
        else:
            v=float(p[-1]) if p[-1]!='-' else float(p[-2])
    except ValueError: continue
    rows.setdefault(name,{})[rnd]=v
for k in rows:
    if 'separate' in k: print(' / '.join(f"{v:,.0f}" for _,v in sorted(rows[k].items())), '|', k)
def r(a,b):
    A=rows[a];B=rows[b]; return ' / '.join(f"{A[i]/B[i]*100:.0f}%" for i in sorted(A))
S='gRPC sample (stream, batches of 8, 2 ahead, separate process)'
print('L1/stream', r('learner sampling path (batches of 8, 1 batch ahead, into tensors, separate process)',S))
print('L2/stream', r('learner sampling path (batches of 8, 2 batches ahead, into tensors, separate process)',S))
print('L1/od1', r('learner sampling path (batches of 8, 1 batch ahead, into tensors, separate process)','gRPC sample (on demand, batches of 8, 1 credit ahead, separate process)'))
print('L2/od2', r('learner sampling path (batches of 8, 2 batches ahead, into tensors, separate process)','gRPC sample (on demand, batches of 8, 2 credits ahead, separate process)'))
print('L1u/streamu', r('learner sampling path (batches of 8, 1 batch ahead, into tensors, separate process, Unix socket)','gRPC sample (stream, batches of 8, 2 ahead, separate process, Unix socket)'))
print('L1u/od1u', r('learner sampling path (batches of 8, 1 batch ahead, into tensors, separate process, Unix socket)','gRPC sample (on demand, batches of 8, 1 credit ahead, separate process, Unix socket)'))
print('stream/TD', r(S,'Reverb sample (TrajectoryDataset, batches of 8, separate process)'))
print('unary/Client.sample', r('gRPC sample (batches of 8, separate process)','Reverb sample (Client.sample, batches of 8, separate process)'))
print('insert/TW', r('gRPC insert (stream, separate process)','Reverb insert (TrajectoryWriter, separate process)'))
print('insertu/TW', r('gRPC insert (stream, separate process, Unix socket)','Reverb insert (TrajectoryWriter, separate process)'))
print('od1/TD', r('gRPC sample (on demand, batches of 8, 1 credit ahead, separate process)','Reverb sample (TrajectoryDataset, batches of 8, separate process)'))
print('od2/TD', r('gRPC sample (on demand, batches of 8, 2 credits ahead, separate process)','Reverb sample (TrajectoryDataset, batches of 8, separate process)'))
print('tonic/TD', r("gRPC sample (stream, batches of 8, 2 ahead, tonic's Streaming, separate process)",'Reverb sample (TrajectoryDataset, batches of 8, separate process)'))
print('upd64s/R64', r('gRPC priority updates (stream, 64 per message, separate process)','Reverb priority updates (64 per call, separate process)'))
print('upd64/R64', r('gRPC priority updates (64 per call, separate process)','Reverb priority updates (64 per call, separate process)'))
print('upd256s/R256', r('gRPC priority updates (stream, 256 per message, separate process)','Reverb priority updates (256 per call, separate process)'))
print('upd256/R256', r('gRPC priority updates (256 per call, separate process)','Reverb priority updates (256 per call, separate process)'))
