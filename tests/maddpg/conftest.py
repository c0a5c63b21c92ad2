import sys
from pathlib import Path

# Make the synthetic-data helpers importable from the test modules of this folder.
sys.path.insert(0, str(Path(__file__).parent))
