"""The PD law of examples/pymavlink_pd, written on the aerial-hil controller SDK."""

from sdk_pd.law import PDLaw

__all__ = ["PDLaw"]
