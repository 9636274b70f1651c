"""What users read: metrics, run outputs, figures, reports, the paper reproduction, batches."""
