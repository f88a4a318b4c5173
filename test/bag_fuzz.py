"""Random damage anywhere in a bag: the properties recovery must keep.

    .venv/bin/python test/bag_fuzz.py [cases] [seed]

For a closed bag and a crashed one (no summary), overwrite 1..64 random bytes at a random
offset (past the magic), in 30 % of the cases also cut the file somewhere after it, and check:
  1. BagReader opens and reads without raising;
  2. what it reads is written data only (no garbage message), per topic in order;
  3. every chunk the damage does not touch is read (except: a crashed bag whose first
     chunk, the only one holding the definitions, is damaged where salvage cannot help);
  4. reindex succeeds (it verifies its output) or refuses in one line when nothing is
     recoverable, and rosbags' Reader, AnyReader and mcap's default reader read exactly
     what BagReader read.
"""
from __future__ import annotations

import collections
import random
import shutil
import sys
import tempfile
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import test_bag_recovery as T  # noqa: E402
from smartbeam_ros.bag import BagReader  # noqa: E402
from smartbeam_ros.bag.reindex import ReindexError, reindex  # noqa: E402


def by_topic(rows):
    out = collections.defaultdict(list)
    for t, log, data in rows:
        out[t].append((log, bytes(data)))
    return dict(out)


def main(n=200, seed=1):
    rng = random.Random(seed)
    tmp = Path(tempfile.mkdtemp(prefix='bagfuzz'))
    msgs = T.messages(300)
    base = {}
    for closed in (True, False):
        mcap = T.write(tmp / f'base_{closed}', msgs, close=closed)
        base[closed] = (mcap.read_bytes(), T.chunk_messages(mcap))
    written = by_topic((t, log, d) for t, d, log, _ in msgs)
    stats = collections.Counter()
    failures = []
    t0 = time.monotonic()
    for i in range(n):
        closed = rng.random() < 0.5
        data, chunks = base[closed]
        length = rng.choice([1, 4, 16, 16, 64])
        at = rng.randrange(8, len(data) - 1)
        bad = bytearray(data)
        bad[at:at + length] = rng.randbytes(min(length, len(data) - at))
        cut = len(bad)
        if rng.random() < 0.3:   # and the writer was killed / the disk filled up later on
            cut = rng.randrange(at, len(bad))
            del bad[cut:]
        bag = tmp / f'b{i}'
        bag.mkdir()
        (bag / f'b{i}_0.mcap').write_bytes(bytes(bad))
        case = f'#{i} closed={closed} at={at} len={length} cut={cut}'
        try:
            r = BagReader(str(bag))
            rows = [(t, log, d) for t, d, log, _ in r.messages()]
            got = by_topic(rows)
            for t, v in got.items():   # 2: a subsequence of what was written
                it = iter(written.get(t, []))
                assert all(x in it for x in v), f'{case}: alien or reordered message on {t}'
            untouched = [c for c in chunks if (c[0] + c[1] <= at or c[0] >= at + length)
                         and c[0] + c[1] <= cut]
            has_summary = closed and cut == len(data)   # a cut takes the summary with it
            defs_hit = not has_summary and chunks[0][0] <= at < chunks[0][0] + chunks[0][1]
            for off, ln, crow in untouched:   # 3
                if defs_hit:
                    continue
                for t, log, d in crow:
                    assert (log, bytes(d)) in got.get(t, []), f'{case}: lost untouched chunk {off}'
            try:   # 4
                rep = reindex(str(bag))
            except ReindexError as exc:
                assert not rows and 'nothing recoverable' in str(exc), f'{case}: {exc}'
                stats['nothing recoverable'] += 1
                continue
            others = T.read_with_others(bag)
            dropped = any('dropped' in note for note in rep.notes)
            for name, o in others.items():
                if dropped:   # channels without any schema: the reader keeps their raw bytes
                    stats['dropped channel'] += 1
                    assert all(o[t] == got[t] for t in o), f'{case}: {name} differs'
                    continue
                assert o == got, f'{case}: {name} reads {sum(map(len, o.values()))} not {len(rows)}'
            stats['ok'] += 1
            stats['skipped' if rep.skipped else 'no-skip'] += 1
            stats[rep.action] += 1
            if len(rows) < sum(map(len, written.values())):
                stats['lost some'] += 1
        except Exception as exc:  # noqa: BLE001
            failures.append(f'{case}: {exc.__class__.__name__}: {exc}')
            traceback.print_exc()
            (tmp / f'FAIL{i}.mcap').write_bytes(bytes(bad))
        finally:
            if not failures or not failures[-1].startswith(case):
                shutil.rmtree(bag, ignore_errors=True)
    dt = time.monotonic() - t0
    print(f'{n} cases (seed {seed}) in {dt:.1f} s: {dict(stats)}; {len(failures)} failures')
    for f in failures:
        print('  ' + f)
    if not failures:
        shutil.rmtree(tmp, ignore_errors=True)
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main(*(int(a) for a in sys.argv[1:])))
