#!/usr/bin/env bash
# run the hacked bench; when it marks the learner rows, record system-wide for 3 s (TCP rows)
source /work/main/.deps/env.sh
cd /work/main
rm -f /tmp/r42/perf.data
XX_MARK=1 /tmp/r42/fa-ddqn-hack replay bench --transitions 4000 --priority-updates 20000 2>/tmp/r42/prof.err >/tmp/r42/prof.out &
pid=$!
while ! grep -q XXMARK /tmp/r42/prof.err; do sleep 0.1; done
sleep 1.5
perf record -a -F 4999 -g -o /tmp/r42/perf.data -- sleep 1.2 2>/tmp/r42/perf.err
wait $pid
grep learner /tmp/r42/prof.out
