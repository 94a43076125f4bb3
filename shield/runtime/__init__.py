"""The runtime shield: every control period, verify the policy's proposal or veto it.

Pure decision logic lives here (`decide` is what the tests and benchmarks exercise); the
zenoh node in shield/node.py only moves messages in and out.
"""

__all__ = ["ShieldSettings", "load_shield_settings", "Shield", "DecisionInput"]


def __getattr__(name: str):  # lazy: importing the package does no work
    if name in ("ShieldSettings", "load_shield_settings", "FallbackCandidate"):
        from shield.runtime import settings

        return getattr(settings, name)
    if name in ("Shield", "DecisionInput"):
        from shield.runtime import decision

        return getattr(decision, name)
    raise AttributeError(name)
