"""What is drawn on the model and measured over time: markers, cracks, sensors,
monitoring store, alerts, charts, reinspection missions."""
