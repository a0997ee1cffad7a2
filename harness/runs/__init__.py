"""What every run stands on: the run context (cache, workers, progress), the run folder (manifests, atomic
writes, locks), the ICP executor, timings, the pair log, the sequence list, the scripts' support.
"""
