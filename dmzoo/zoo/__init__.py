"""The model zoo: verified, versioned, self-describing checkpoints, local or on a Hugging Face Hub.

``load("name[@rev]" | path | "hf://org/name@rev")`` rebuilds a module from ``config.yaml`` and
``model.safetensors`` after checking the sha256 of every file against its model card;
``publish(export_dir, name)`` adds a revision to the local zoo (``$DMZOO_HOME``) or a Hub repository.
"""

from .api import (Source, dataset_card, find_export, list_entries, load, load_agent, load_model, parse_source, publish,
                  resolve, stage_entry)
from .card import build_card, read_card, write_card
from .entry import ALLOWED_FILES, ChecksumError, verify_entry
from .hub import HubZoo
from .local import EntryRef, LocalZoo, ShippedZoo, default_zoo_root, revision_id

__all__ = ["ALLOWED_FILES", "ChecksumError", "EntryRef", "HubZoo", "LocalZoo", "ShippedZoo", "Source", "build_card",
           "dataset_card", "default_zoo_root", "find_export", "list_entries", "load", "load_agent", "load_model",
           "parse_source", "publish", "read_card", "resolve", "revision_id", "stage_entry", "verify_entry",
           "write_card"]
