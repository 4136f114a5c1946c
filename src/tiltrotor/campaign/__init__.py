"""Many flights under sampled uncertainty on Dask: the plan (:mod:`.plan`: the campaign file
and what run i flies), the Parquet store (:mod:`.store`), the runner (:mod:`.runner`: the
cluster, its warm-up, the window of tasks), one flight on a worker (:mod:`.worker`) and the
tables (:mod:`.tables`)."""

from .plan import (
    FLIGHTS_PER_TASK,
    FLUSH_ROWS,
    MAX_FLIGHTS,
    REPORT_DIR,
    TIMING_COLUMNS,
    TRAJECTORIES,
    WINDOW_PER_WORKER,
    Campaign,
    Plan,
    load_campaign,
    shipped_campaigns,
)
from .runner import (
    CampaignInterrupted,
    build_controller,
    check_cluster_options,
    run_campaign,
)
from .store import Store, check_store, parquet_bytes, read_store, store_columns
from .tables import (
    SUMMARY_METRICS,
    chance_table,
    compare_table,
    consistency_table,
    grid_success,
    markdown_table,
    summary_table,
)
from .worker import execute

__all__ = [
    "Campaign",
    "Plan",
    "load_campaign",
    "shipped_campaigns",
    "run_campaign",
    "read_store",
    "CampaignInterrupted",
    "TIMING_COLUMNS",
    "MAX_FLIGHTS",
    "WINDOW_PER_WORKER",
    "FLIGHTS_PER_TASK",
    "check_cluster_options",
    "FLUSH_ROWS",
    "REPORT_DIR",
    "SUMMARY_METRICS",
    "Store",
    "TRAJECTORIES",
    "build_controller",
    "check_store",
    "compare_table",
    "consistency_table",
    "chance_table",
    "execute",
    "grid_success",
    "markdown_table",
    "parquet_bytes",
    "store_columns",
    "summary_table",
]
