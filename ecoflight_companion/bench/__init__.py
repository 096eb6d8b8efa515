"""The paper's experiment: one trial (`trial`), the resumable runner (`runner`) and
the report with its figures (`report`).
"""
