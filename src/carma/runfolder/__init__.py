"""A run folder (``--out``): its layout, its typed records, its writer and its reader, in one place.

The output folder is locked while a run uses it, and carma deletes only its own files.

Layout of ``OUT/``::

    run.json                  configuration, counts, timings, every reasoner call (at the end)
    prompts.jsonl             the journal: one line per answered prompt, a resumed run's input
    grounding.jsonl           answers the world state changed, corrected or rejected, and why
    <ts>_id_<person>.json     the events (what Memory holds), in the dataset's format
    triplets.jsonl, .csv      the same events as one table, in time order
    answers/<ts>_id_<person>.json  the answer stream as the paper's system wrote it (a file
                              when a person's answer changes and is not idle): what TSR scores
    prompts/<ts>_id_<person>.jpg   prompt mosaics (``--save-prompts``)
    cache/                    the VLM response cache
    memory.db                 the default Memory
    .carma/lock               held (``flock``) by the run using the folder; says who that is
    .carma/files              every file the runs of this folder wrote, listed *before* it is
                              written, so ``--overwrite`` removes those and nothing else

The lock is an advisory ``flock`` on ``.carma/lock``: the kernel drops it when the holder
dies (SIGKILL, power cut), so ``--resume`` after a crash never finds a stale lock.

A folder may come from anyone (``--resume`` of a folder you were sent): carma opens nothing
in it through a symlink (``O_NOFOLLOW``; a planted ``.carma/lock -> ~/.bashrc`` is refused,
never truncated), reads its journal, manifest and ``run.json`` with the discipline of
:mod:`carma.untrusted`, and ``--overwrite`` empties ``cache/`` of cache entries only.
"""

from carma.runfolder.folder import OutputFolder
from carma.runfolder.layout import (
    ANSWERS_DIR,
    CACHE_DIR,
    GROUNDING_FILE,
    JOURNAL,
    LOCK_FILE,
    MANIFEST,
    MEMORY_DB,
    PROMPTS_DIR,
    RUN_FILE,
    TRIPLET_COLUMNS,
    TRIPLETS_CSV,
    TRIPLETS_JSONL,
    default_memory_url,
    is_result_name,
    mosaic_path,
    parse_result_name,
    result_name,
    triplet_rows,
    triplet_tables,
)
from carma.runfolder.records import PromptRecord, RunRecord, read_journal, read_run_record

__all__ = [
    "ANSWERS_DIR",
    "CACHE_DIR",
    "GROUNDING_FILE",
    "JOURNAL",
    "LOCK_FILE",
    "MANIFEST",
    "MEMORY_DB",
    "PROMPTS_DIR",
    "RUN_FILE",
    "TRIPLETS_CSV",
    "TRIPLETS_JSONL",
    "TRIPLET_COLUMNS",
    "OutputFolder",
    "PromptRecord",
    "RunRecord",
    "default_memory_url",
    "is_result_name",
    "mosaic_path",
    "parse_result_name",
    "read_journal",
    "read_run_record",
    "result_name",
    "triplet_rows",
    "triplet_tables",
]
