import sys
from pathlib import Path

# tests import their shared helpers (numdiff) as top-level modules
sys.path.insert(0, str(Path(__file__).parent))

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
