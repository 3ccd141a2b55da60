#!/usr/bin/env bash
# Issue 5's measurement: the fused map on generated recordings with a moving camera
# and obstacles, each with stereo depth and as an RGB-D copy (--depth), degraded
# oracle detections.  Writes each run's map table into docs/benchmarks.md (blocks
# map-NAME); the full `orbitsight eval` output of every run stays in OUT/eval-map.
#   map60     seed 91001, 60 frames (open space, a fuel tank, a handrail, debris)
#   map40h    seed 91005, 40 frames, one moving object (hull, brackets, a cable)
#   map92001  seeds 92001-92003, 60 frames (92003: one moving object), chosen in
#   map92002  the fifth session before any of them was run
#   map92003
# SET=heldout runs instead the three recordings fixed in the ninth session for a
# held-out check (blocks map-ho93101 ... into MD); the ninth session then found and
# fixed three faults on them, so they are held out for its starting code only:
#   ho93101   seed 93101, 60 frames, one moving object
#   ho93102   seed 93102, 60 frames
#   ho93103   seed 93103, 60 frames, one moving object
# SET=fresh: three more, fixed at the end of the ninth session and run once on its
# final code (blocks map-fr93201 ...); develop nothing on them:
#   fr93201   seed 93201, 60 frames, one moving object
#   fr93202   seed 93202, 60 frames
#   fr93203   seed 93203, 60 frames, one moving object
# (the tenth session then developed on fr93201's fault, so that set is held out for
# the ninth session's final code only.)
# SET=fresh2: three more, fixed at the tenth session's start before any was
# generated, run once on its final code (blocks map-f2933NN); develop nothing on them:
#   f293301   seed 93301, 60 frames, one moving object
#   f293302   seed 93302, 60 frames
#   f293303   seed 93303, 60 frames, one moving object
# SET=fresh3: three more, fixed at the eleventh session's start before any was
# generated, run once on its final code (blocks map-f393NN); develop nothing on them:
#   f393401   seed 93401, 60 frames, one moving object
#   f393402   seed 93402, 60 frames
#   f393403   seed 93403, 60 frames, one moving object
# (the eleventh session then traced f393401's target reported as an obstacle, so that
# set is held out for its final code only.)
# SET=fresh4: three more, fixed in the eleventh session before any was generated, for
# checking a fix of that fault (none was made), then run once on its final code
# (blocks map-f493NN); develop nothing on them:
#   f493501   seed 93501, 60 frames, one moving object
#   f493502   seed 93502, 60 frames
#   f493503   seed 93503, 60 frames, one moving object
# SET=fresh5: three more, fixed at the twelfth session's start before any was
# generated, and run once on the thirteenth session's final code (blocks map-f593NN;
# that session's end was the first final code after the twelfth); since then they are
# no longer held out:
#   f593601   seed 93601, 60 frames, one moving object
#   f593602   seed 93602, 60 frames
#   f593603   seed 93603, 60 frames, one moving object
# (the thirteenth session then changed how moving tracks are reported on what it saw
# there, so they are development data for that too)
# SET=fresh6: three more, fixed at the thirteenth session's end before any was
# generated, and run once on the fourteenth session's final code (blocks map-f693NN);
# from then on they are no longer held out:
#   f693701   seed 93701, 60 frames, one moving object
#   f693702   seed 93702, 60 frames
#   f693703   seed 93703, 60 frames, one moving object
# SET=fresh7: three more, fixed at the fourteenth session's end before any was
# generated, and run once on the fifteenth session's final code (blocks map-f793NN);
# from then on they are no longer held out:
#   f793801   seed 93801, 60 frames, one moving object
#   f793802   seed 93802, 60 frames
#   f793803   seed 93803, 60 frames, one moving object
# SET=fresh8: three more, fixed at the fifteenth session's end before any was
# generated, and run once on the sixteenth session's final code (blocks map-f893NN);
# from then on they are no longer held out:
#   f893901   seed 93901, 60 frames, one moving object
#   f893902   seed 93902, 60 frames
#   f893903   seed 93903, 60 frames, one moving object
# SET=fresh9: three more, fixed at the sixteenth session's end before any was
# generated, and run once on the seventeenth session's final code (blocks
# map-f994NN); from then on they are no longer held out:
#   f994001   seed 94001, 60 frames, one moving object
#   f994002   seed 94002, 60 frames
#   f994003   seed 94003, 60 frames, one moving object
# SET=fresh10: three more, fixed at the seventeenth session's end before any was
# generated, and run once on the eighteenth session's final code (blocks
# map-f1094NNN); from then on they are no longer held out:
#   f1094101  seed 94101, 60 frames, one moving object
#   f1094102  seed 94102, 60 frames
#   f1094103  seed 94103, 60 frames, one moving object
# SET=fresh11: three more, fixed at the eighteenth session's end before any was
# generated, and run once on the nineteenth session's final code (blocks
# map-f1194NNN); from then on they are no longer held out:
#   f1194201  seed 94201, 60 frames, one moving object
#   f1194202  seed 94202, 60 frames
#   f1194203  seed 94203, 60 frames, one moving object
# SET=fresh12: three more, fixed at the nineteenth session's end before any was
# generated, and run once first thing in the twentieth session on the nineteenth's
# final code (blocks map-f1294NNN); from then on they are no longer held out:
#   f1294301  seed 94301, 60 frames, one moving object
#   f1294302  seed 94302, 60 frames
#   f1294303  seed 94303, 60 frames, one moving object
# SET=fresh13: three more, fixed at the twentieth session's end before any was
# generated, and run once first thing in the twenty-first session on the twentieth's
# final code (blocks map-f1394NNN); from then on they are no longer held out:
#   f1394401  seed 94401, 60 frames, one moving object
#   f1394402  seed 94402, 60 frames
#   f1394403  seed 94403, 60 frames, one moving object
# SET=fresh14: three more, fixed at the twenty-first session's start, after fresh13's
# run and before any of these was generated, and run once first thing in the
# twenty-second session on the twenty-first's final code (blocks map-f1494NNN); from
# then on they are no longer held out:
#   f1494501  seed 94501, 60 frames, one moving object
#   f1494502  seed 94502, 60 frames
#   f1494503  seed 94503, 60 frames, one moving object
# SET=fresh15: three more, fixed at the twenty-second session's start, after fresh14's
# run and before any of these was generated, and run once first thing in the
# twenty-third session on the twenty-second's final code (blocks map-f1594NNN); from
# then on they are no longer held out:
#   f1594601  seed 94601, 60 frames, one moving object
#   f1594602  seed 94602, 60 frames
#   f1594603  seed 94603, 60 frames, one moving object
# SET=fresh16: three more, fixed at the twenty-third session's start, after fresh15's
# run and before any of these was generated, and run once first thing in the
# twenty-fourth session on the twenty-third's final code (blocks map-f1694NNN); from
# then on they are no longer held out:
#   f1694701  seed 94701, 60 frames, one moving object
#   f1694702  seed 94702, 60 frames
#   f1694703  seed 94703, 60 frames, one moving object
# SET=fresh17: three more, fixed at the twenty-fourth session's start, after fresh16's
# run and before any of these was generated, and run once at that session's end on its
# final code (blocks map-f1794NNN); from then on they are no longer held out:
#   f1794801  seed 94801, 60 frames, one moving object
#   f1794802  seed 94802, 60 frames
#   f1794803  seed 94803, 60 frames, one moving object
# SET=fresh18: three more, fixed at the twenty-fourth session's end, after fresh17's
# run and before any of these was generated, and run once in the twenty-fifth session
# on its code after its fringe change (commit d87c159; blocks map-f1894NNN); from then
# on they are no longer held out:
#   f1894901  seed 94901, 60 frames, one moving object
#   f1894902  seed 94902, 60 frames
#   f1894903  seed 94903, 60 frames, one moving object
# SET=fresh19: three more, fixed in the twenty-fifth session, after fresh18's run and
# before any of these was generated, and run once in the twenty-sixth session on its
# code after its fringe change (commit ab2c5b8; blocks map-f1995NNN); from then on they
# are no longer held out:
#   f1995001  seed 95001, 60 frames, one moving object
#   f1995002  seed 95002, 60 frames
#   f1995003  seed 95003, 60 frames, one moving object
# SET=fresh20: three more, fixed in the twenty-sixth session, after fresh19's run and
# before any of these was generated, and run once at the twenty-seventh session's start
# on the twenty-sixth's final code (commit 7552ef7; blocks map-f2095NNN); from then on
# they are no longer held out:
#   f2095101  seed 95101, 60 frames, one moving object
#   f2095102  seed 95102, 60 frames
#   f2095103  seed 95103, 60 frames, one moving object
# SET=fresh21: three more, fixed in the twenty-seventh session, after fresh20's run and
# before any of these was generated, and run once at the twenty-eighth session's start
# on the twenty-seventh's final code (commit ac139a9; blocks map-f2195NNN); from then on
# they are no longer held out:
#   f2195201  seed 95201, 60 frames, one moving object
#   f2195202  seed 95202, 60 frames
#   f2195203  seed 95203, 60 frames, one moving object
# SET=fresh22: three more, fixed in the twenty-eighth session, after fresh21's run and
# before any of these was generated, and run once near the twenty-eighth session's end
# (commit 382bc9f; blocks map-f2295NNN); from then on they are no longer held out:
#   f2295301  seed 95301, 60 frames, one moving object
#   f2295302  seed 95302, 60 frames
#   f2295303  seed 95303, 60 frames, one moving object
# SET=fresh23: three more, fixed in the twenty-eighth session, after fresh22's run and
# before any of these was generated, and run once at the twenty-ninth session's start on
# the twenty-eighth's final code (commit 89daef8; blocks map-f2395NNN); from then on they
# are no longer held out:
#   f2395401  seed 95401, 60 frames, one moving object
#   f2395402  seed 95402, 60 frames
#   f2395403  seed 95403, 60 frames, one moving object
# SET=fresh24: three more, fixed in the twenty-ninth session, after fresh23's run and
# before any of these was generated, and run once at the twenty-ninth session's end on
# its final code (commit a0e3229; blocks map-f2495NNN); from then on they are no longer
# held out:
#   f2495501  seed 95501, 60 frames, one moving object
#   f2495502  seed 95502, 60 frames
#   f2495503  seed 95503, 60 frames, one moving object
# SET=fresh25: three more, fixed in the twenty-ninth session, after fresh24's run and
# before any of these was generated, and run once at the thirtieth session's start on
# the twenty-ninth's final code (commit 19d9a72; blocks map-f2595NNN); from then on they
# are no longer held out:
#   f2595601  seed 95601, 60 frames, one moving object
#   f2595602  seed 95602, 60 frames
#   f2595603  seed 95603, 60 frames, one moving object
# SET=fresh26: three more, fixed in the thirtieth session, after fresh25's run and
# before any of these was generated, run once at the start of the thirty-first session
# on the thirtieth's final code b35403b (blocks map-f2695NNN; development data since):
#   f2695701  seed 95701, 60 frames, one moving object
#   f2695702  seed 95702, 60 frames
#   f2695703  seed 95703, 60 frames, one moving object
# SET=fresh27: three more, fixed in the thirty-first session, after fresh26's run and
# before any of these was generated, run once at that session's end on its final code
# e2594c1 (blocks map-f2795NNN; development data since):
#   f2795801  seed 95801, 60 frames, one moving object
#   f2795802  seed 95802, 60 frames
#   f2795803  seed 95803, 60 frames, one moving object
# SET=fresh28: three more, fixed in the thirty-first session, after fresh27's run and
# before any of these was generated, run once at the thirty-second session's start on
# the thirty-first's final code 730e777 (blocks map-f2895NNN; development data since):
#   f2895901  seed 95901, 60 frames, one moving object
#   f2895902  seed 95902, 60 frames
#   f2895903  seed 95903, 60 frames, one moving object
# SET=fresh29: three more, fixed in the thirty-second session, after fresh28's run and
# before any of these was generated (seeds 96001-96003 are the network bench's, so
# 961NN), run once in that session on its code c8d7813 (blocks map-f2996NNN; development
# data since):
#   f2996101  seed 96101, 60 frames, one moving object
#   f2996102  seed 96102, 60 frames
#   f2996103  seed 96103, 60 frames, one moving object
# SET=fresh30: three more, fixed in the thirty-second session, after fresh29's run and
# before any of these was generated, run once at the start of the thirty-third session on
# the thirty-second's final code 0c6f64d (blocks map-f3096NNN; development data since):
#   f3096201  seed 96201, 60 frames, one moving object
#   f3096202  seed 96202, 60 frames
#   f3096203  seed 96203, 60 frames, one moving object
# SET=fresh31: three more, fixed in the thirty-third session, after fresh30's run and
# before any of these was generated, run once at the start of the thirty-fourth session on
# the thirty-third's final code 9051f53 (blocks map-f3196NNN; development data since):
#   f3196301  seed 96301, 60 frames, one moving object
#   f3196302  seed 96302, 60 frames
#   f3196303  seed 96303, 60 frames, one moving object
# SET=fresh32: three more, fixed in the thirty-fourth session, after fresh31's run and
# before any of these was generated, run once at the start of the thirty-fifth session on
# the thirty-fourth's final code cec913d (blocks map-f3296NNN; development data since):
#   f3296401  seed 96401, 60 frames, one moving object
#   f3296402  seed 96402, 60 frames
#   f3296403  seed 96403, 60 frames, one moving object
# SET=fresh33: three more, fixed in the thirty-fifth session, after fresh32's run and
# before any of these was generated, run once at the end of the thirty-fifth session on
# its final code dd1a986 (blocks map-f3396NNN; development data since):
#   f3396501  seed 96501, 60 frames, one moving object
#   f3396502  seed 96502, 60 frames
#   f3396503  seed 96503, 60 frames, one moving object
# SET=fresh34: three more, fixed in the thirty-fifth session, after fresh33's run and
# before any of these was generated, run once at the very end of that session on its
# final code 524f69f (blocks map-f3496NNN; development data since):
#   f3496601  seed 96601, 60 frames, one moving object
#   f3496602  seed 96602, 60 frames
#   f3496603  seed 96603, 60 frames, one moving object
# SET=fresh35: three more, fixed at the end of the thirty-fifth session, after fresh34's
# run and before any of these was generated, run once at the start of the thirty-sixth
# session on the thirty-fifth's final code 0332bb0 (blocks map-f3596NNN; development data
# since):
#   f3596701  seed 96701, 60 frames, one moving object
#   f3596702  seed 96702, 60 frames
#   f3596703  seed 96703, 60 frames, one moving object
# SET=fresh36: three more, fixed in the thirty-sixth session, after fresh35's run and
# before any of these was generated, run once at the end of that session on its final
# code e4f2b1d (blocks map-f3696NNN; development data since):
#   f3696801  seed 96801, 60 frames, one moving object
#   f3696802  seed 96802, 60 frames
#   f3696803  seed 96803, 60 frames, one moving object
# SET=fresh37: three more, fixed at the end of the thirty-sixth session, after fresh36's
# run and before any of these was generated, run once at the start of the thirty-seventh
# session on the thirty-sixth's final code 6c68c88 (blocks map-f3796NNN; development data
# since):
#   f3796901  seed 96901, 60 frames, one moving object
#   f3796902  seed 96902, 60 frames
#   f3796903  seed 96903, 60 frames, one moving object
# SET=fresh38: three more, fixed in the thirty-seventh session, after fresh37's run and
# before any of these was generated, run once at the start of the thirty-eighth session
# on the thirty-seventh's final code b9139e1 (blocks map-f3897NNN; development data
# since):
#   f3897001  seed 97001, 60 frames, one moving object
#   f3897002  seed 97002, 60 frames
#   f3897003  seed 97003, 60 frames, one moving object
# SET=fresh39: three more, fixed in the thirty-eighth session, after fresh38's run and
# before any of these was generated, run once at the start of the thirty-ninth session
# on the thirty-eighth's final code db51540 (blocks map-f3997NNN; development data
# since):
#   f3997101  seed 97101, 60 frames, one moving object
#   f3997102  seed 97102, 60 frames
#   f3997103  seed 97103, 60 frames, one moving object
# SET=fresh40: three more, fixed in the thirty-ninth session, after fresh39's run and
# before any of these was generated, run once at the start of the fortieth session on
# the thirty-ninth's final code e62856b (blocks map-f4097NNN; development data since):
#   f4097201  seed 97201, 60 frames, one moving object
#   f4097202  seed 97202, 60 frames
#   f4097203  seed 97203, 60 frames, one moving object
# SET=fresh41: three more, fixed in the fortieth session, after fresh40's run and
# before any of these was generated, run once at the start of the forty-first session on
# the fortieth's final code cab9f32 (blocks map-f4197NNN; development data since):
#   f4197301  seed 97301, 60 frames, one moving object
#   f4197302  seed 97302, 60 frames
#   f4197303  seed 97303, 60 frames, one moving object
# SET=fresh42: three more, fixed in the forty-first session, after fresh41's run and
# before any of these was generated, run once at the start of the forty-second session on
# the forty-first's final code fbb42fb (blocks map-f4297NNN; development data since):
#   f4297401  seed 97401, 60 frames, one moving object
#   f4297402  seed 97402, 60 frames
#   f4297403  seed 97403, 60 frames, one moving object
# SET=fresh43: three more, fixed at the start of the forty-second session, after
# fresh42's run and before any of these was generated, run once at the end of that
# session on its code bb18bb5 (blocks map-f4397NNN; development data since):
#   f4397501  seed 97501, 60 frames, one moving object
#   f4397502  seed 97502, 60 frames
#   f4397503  seed 97503, 60 frames, one moving object
# SET=fresh44: three more, fixed in the forty-second session, after fresh43's run and
# before any of these was generated, run once at the start of the forty-third session
# on the forty-second's code bb18bb5 (blocks map-f4497NNN; development data since):
#   f4497601  seed 97601, 60 frames, one moving object
#   f4497602  seed 97602, 60 frames
#   f4497603  seed 97603, 60 frames, one moving object
# SET=fresh45: three more, fixed in the forty-third session, after fresh44's run and
# before any of these was generated, run once at the end of that session on its code
# 62354e6 (blocks map-f4597NNN; development data since):
#   f4597701  seed 97701, 60 frames, one moving object
#   f4597702  seed 97702, 60 frames
#   f4597703  seed 97703, 60 frames, one moving object
# SET=fresh46: three more, fixed at the end of the forty-third session, after fresh45's
# run and before any of these was generated, run once at the start of the forty-fourth
# session on the forty-third's final code 515882c (blocks map-f4697NNN; development data
# since):
#   f4697801  seed 97801, 60 frames, one moving object (asked for; none moves)
#   f4697802  seed 97802, 60 frames
#   f4697803  seed 97803, 60 frames, one moving object
# SET=fresh47: three more, fixed at the start of the forty-fourth session, after
# fresh46's run and before any of these was generated, run once at the end of that
# session on its code 477b631 (blocks map-f4797NNN; development data since):
#   f4797901  seed 97901, 60 frames, one moving object
#   f4797902  seed 97902, 60 frames
#   f4797903  seed 97903, 60 frames, one moving object
# SET=fresh48: three more, fixed at the end of the forty-fourth session, after
# fresh47's run and before any of these was generated, to be run once on a later final
# code (blocks map-f4898NNN); develop nothing on them:
#   f4898001  seed 98001, 60 frames, one moving object
#   f4898002  seed 98002, 60 frames
#   f4898003  seed 98003, 60 frames, one moving object
set -euo pipefail
PY=${PY:-.venv/bin/python}
SET=${SET:-dev}
OUT=${OUT:-out}/eval-map
MD=${MD:-docs/benchmarks.md}
mkdir -p "$OUT"
rm -f "$OUT/blocks.md"
if [ "$SET" = heldout ]; then
  RUNS=$'ho93101 93101 60 1\nho93102 93102 60 0\nho93103 93103 60 1'
elif [ "$SET" = fresh ]; then
  RUNS=$'fr93201 93201 60 1\nfr93202 93202 60 0\nfr93203 93203 60 1'
elif [ "$SET" = fresh2 ]; then
  RUNS=$'f293301 93301 60 1\nf293302 93302 60 0\nf293303 93303 60 1'
elif [ "$SET" = fresh3 ]; then
  RUNS=$'f393401 93401 60 1\nf393402 93402 60 0\nf393403 93403 60 1'
elif [ "$SET" = fresh4 ]; then
  RUNS=$'f493501 93501 60 1\nf493502 93502 60 0\nf493503 93503 60 1'
elif [ "$SET" = fresh5 ]; then
  RUNS=$'f593601 93601 60 1\nf593602 93602 60 0\nf593603 93603 60 1'
elif [ "$SET" = fresh6 ]; then
  RUNS=$'f693701 93701 60 1\nf693702 93702 60 0\nf693703 93703 60 1'
elif [ "$SET" = fresh7 ]; then
  RUNS=$'f793801 93801 60 1\nf793802 93802 60 0\nf793803 93803 60 1'
elif [ "$SET" = fresh8 ]; then
  RUNS=$'f893901 93901 60 1\nf893902 93902 60 0\nf893903 93903 60 1'
elif [ "$SET" = fresh9 ]; then
  RUNS=$'f994001 94001 60 1\nf994002 94002 60 0\nf994003 94003 60 1'
elif [ "$SET" = fresh10 ]; then
  RUNS=$'f1094101 94101 60 1\nf1094102 94102 60 0\nf1094103 94103 60 1'
elif [ "$SET" = fresh11 ]; then
  RUNS=$'f1194201 94201 60 1\nf1194202 94202 60 0\nf1194203 94203 60 1'
elif [ "$SET" = fresh12 ]; then
  RUNS=$'f1294301 94301 60 1\nf1294302 94302 60 0\nf1294303 94303 60 1'
elif [ "$SET" = fresh13 ]; then
  RUNS=$'f1394401 94401 60 1\nf1394402 94402 60 0\nf1394403 94403 60 1'
elif [ "$SET" = fresh14 ]; then
  RUNS=$'f1494501 94501 60 1\nf1494502 94502 60 0\nf1494503 94503 60 1'
elif [ "$SET" = fresh15 ]; then
  RUNS=$'f1594601 94601 60 1\nf1594602 94602 60 0\nf1594603 94603 60 1'
elif [ "$SET" = fresh16 ]; then
  RUNS=$'f1694701 94701 60 1\nf1694702 94702 60 0\nf1694703 94703 60 1'
elif [ "$SET" = fresh17 ]; then
  RUNS=$'f1794801 94801 60 1\nf1794802 94802 60 0\nf1794803 94803 60 1'
elif [ "$SET" = fresh18 ]; then
  RUNS=$'f1894901 94901 60 1\nf1894902 94902 60 0\nf1894903 94903 60 1'
elif [ "$SET" = fresh19 ]; then
  RUNS=$'f1995001 95001 60 1\nf1995002 95002 60 0\nf1995003 95003 60 1'
elif [ "$SET" = fresh20 ]; then
  RUNS=$'f2095101 95101 60 1\nf2095102 95102 60 0\nf2095103 95103 60 1'
elif [ "$SET" = fresh21 ]; then
  RUNS=$'f2195201 95201 60 1\nf2195202 95202 60 0\nf2195203 95203 60 1'
elif [ "$SET" = fresh22 ]; then
  RUNS=$'f2295301 95301 60 1\nf2295302 95302 60 0\nf2295303 95303 60 1'
elif [ "$SET" = fresh23 ]; then
  RUNS=$'f2395401 95401 60 1\nf2395402 95402 60 0\nf2395403 95403 60 1'
elif [ "$SET" = fresh24 ]; then
  RUNS=$'f2495501 95501 60 1\nf2495502 95502 60 0\nf2495503 95503 60 1'
elif [ "$SET" = fresh25 ]; then
  RUNS=$'f2595601 95601 60 1\nf2595602 95602 60 0\nf2595603 95603 60 1'
elif [ "$SET" = fresh26 ]; then
  RUNS=$'f2695701 95701 60 1\nf2695702 95702 60 0\nf2695703 95703 60 1'
elif [ "$SET" = fresh27 ]; then
  RUNS=$'f2795801 95801 60 1\nf2795802 95802 60 0\nf2795803 95803 60 1'
elif [ "$SET" = fresh28 ]; then
  RUNS=$'f2895901 95901 60 1\nf2895902 95902 60 0\nf2895903 95903 60 1'
elif [ "$SET" = fresh29 ]; then
  RUNS=$'f2996101 96101 60 1\nf2996102 96102 60 0\nf2996103 96103 60 1'
elif [ "$SET" = fresh30 ]; then
  RUNS=$'f3096201 96201 60 1\nf3096202 96202 60 0\nf3096203 96203 60 1'
elif [ "$SET" = fresh31 ]; then
  RUNS=$'f3196301 96301 60 1\nf3196302 96302 60 0\nf3196303 96303 60 1'
elif [ "$SET" = fresh32 ]; then
  RUNS=$'f3296401 96401 60 1\nf3296402 96402 60 0\nf3296403 96403 60 1'
elif [ "$SET" = fresh33 ]; then
  RUNS=$'f3396501 96501 60 1\nf3396502 96502 60 0\nf3396503 96503 60 1'
elif [ "$SET" = fresh34 ]; then
  RUNS=$'f3496601 96601 60 1\nf3496602 96602 60 0\nf3496603 96603 60 1'
elif [ "$SET" = fresh35 ]; then
  RUNS=$'f3596701 96701 60 1\nf3596702 96702 60 0\nf3596703 96703 60 1'
elif [ "$SET" = fresh36 ]; then
  RUNS=$'f3696801 96801 60 1\nf3696802 96802 60 0\nf3696803 96803 60 1'
elif [ "$SET" = fresh37 ]; then
  RUNS=$'f3796901 96901 60 1\nf3796902 96902 60 0\nf3796903 96903 60 1'
elif [ "$SET" = fresh38 ]; then
  RUNS=$'f3897001 97001 60 1\nf3897002 97002 60 0\nf3897003 97003 60 1'
elif [ "$SET" = fresh39 ]; then
  RUNS=$'f3997101 97101 60 1\nf3997102 97102 60 0\nf3997103 97103 60 1'
elif [ "$SET" = fresh40 ]; then
  RUNS=$'f4097201 97201 60 1\nf4097202 97202 60 0\nf4097203 97203 60 1'
elif [ "$SET" = fresh41 ]; then
  RUNS=$'f4197301 97301 60 1\nf4197302 97302 60 0\nf4197303 97303 60 1'
elif [ "$SET" = fresh42 ]; then
  RUNS=$'f4297401 97401 60 1\nf4297402 97402 60 0\nf4297403 97403 60 1'
elif [ "$SET" = fresh43 ]; then
  RUNS=$'f4397501 97501 60 1\nf4397502 97502 60 0\nf4397503 97503 60 1'
elif [ "$SET" = fresh44 ]; then
  RUNS=$'f4497601 97601 60 1\nf4497602 97602 60 0\nf4497603 97603 60 1'
elif [ "$SET" = fresh45 ]; then
  RUNS=$'f4597701 97701 60 1\nf4597702 97702 60 0\nf4597703 97703 60 1'
elif [ "$SET" = fresh46 ]; then
  RUNS=$'f4697801 97801 60 1\nf4697802 97802 60 0\nf4697803 97803 60 1'
elif [ "$SET" = fresh47 ]; then
  RUNS=$'f4797901 97901 60 1\nf4797902 97902 60 0\nf4797903 97903 60 1'
elif [ "$SET" = fresh48 ]; then
  RUNS=$'f4898001 98001 60 1\nf4898002 98002 60 0\nf4898003 98003 60 1'
elif [ "$SET" = dev ]; then
  RUNS=$'map60 91001 60 0\nmap40h 91005 40 1\nmap92001 92001 60 0\nmap92002 92002 60 0\nmap92003 92003 60 1'
else
  echo "SET must be dev, heldout, fresh, fresh2, fresh3, fresh4, fresh5, fresh6, fresh7, fresh8, fresh9, fresh10, fresh11, fresh12, fresh13, fresh14, fresh15, fresh16, fresh17, fresh18, fresh19, fresh20, fresh21, fresh22, fresh23, fresh24, fresh25, fresh26, fresh27, fresh28, fresh29, fresh30, fresh31, fresh32, fresh33, fresh34, fresh35, fresh36, fresh37, fresh38, fresh39, fresh40, fresh41, fresh42, fresh43, fresh44, fresh45, fresh46, fresh47 or fresh48, got '$SET'" >&2
  exit 2
fi
while read -r name seed frames moving; do
  for kind in stereo rgbd; do
    run=$name; extra=""
    if [ "$kind" = rgbd ]; then run=${name}d; extra="--depth"; fi
    $PY -m orbitsight generate --out "$OUT/$run" --frames "$frames" --seed "$seed" \
      --moving "$moving" $extra --workers 2 --overwrite --quiet
    $PY -m orbitsight run "$OUT/$run" --out "$OUT/${run}_out" --detector oracle --degrade --quiet
    $PY -m orbitsight eval "$OUT/$run" "$OUT/${run}_out" --md "$OUT/blocks.md" --label "$run" \
      > "$OUT/${run}_eval.txt"
  done
done <<< "$RUNS"
$PY - "$OUT/blocks.md" "$MD" <<'PYEOF'
import re
import sys
from pathlib import Path

from orbitsight.bench import replace_block

blocks, md = Path(sys.argv[1]).read_text(), Path(sys.argv[2])
text = md.read_text()
for name, body in re.findall(r"<!-- (map-[\w-]+):start -->\n(.*?)\n<!-- \1:end -->", blocks, re.S):
    text = replace_block(text, body, name)
md.write_text(text)
PYEOF
echo "map tables written into $MD; full reports in $OUT/*_eval.txt"
