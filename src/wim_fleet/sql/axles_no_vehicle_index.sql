-- No question reads the axles by vehicle (a vehicle's history reads vehicles): one
-- index less to keep up for each of the ~56 axle rows a passage writes.
DROP INDEX axles_vehicle;
