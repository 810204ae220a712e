"""Writer process for the kill test: stores synthetic tests one by one, printing ``stored <id>`` after each.

Run from the repository root as ``python -m tests.dataset._kill_writer CAMPAIGN.h5 N``; resumes an existing campaign (skipping stored samples).
Importing this module does nothing.
"""

import sys


def main(path: str, n: int) -> None:
    from pathlib import Path

    from dataset import CampaignWriter
    from tests.dataset.synth import make_entry

    ids = [f"S{i + 1:02d}" for i in range(n)]
    p = Path(path)
    meta = p.with_suffix(".tests") / "campaign.json"
    writer = (CampaignWriter.open(p) if meta.exists()
              else CampaignWriter.create(p, material="tpu-a", simulated=True, plan=ids))
    with writer:
        done = {e.sample_id for e in writer.entries() if e.status == "ok"}
        for k, sid in enumerate(ids):
            if sid in done:
                continue
            writer.add_test(make_entry(sid, writer.next_attempt(sid), thickness_mm=1.0 + 0.1 * k,
                                       n_trace=150_000, photo_shape=(800, 1000), seed=k))
            print(f"stored {sid}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
