//! CSV input: good files give the column; malformed ones give errors naming line and column.

use analysis::csv_input::{read_columns, read_series, read_series_file};
use analysis::CsvError;

#[test]
fn a_named_column_is_read_in_order_with_comments_blanks_and_other_delimiters() {
    let text =
        "# tracked run 12\ntime,K_n,gamma\n0.0, 0.9 ,2.2\n\n0.2,1.1,2.2\n# pause\n0.4,0.05,2.3\n";
    let s = read_series(text.as_bytes(), "K_n", 5.0).unwrap();
    assert_eq!(s.values, vec![0.9, 1.1, 0.05]);
    assert_eq!(s.rate_hz, 5.0);
    let tabs = "t\tK\n0\t1.5\n1\t2.5\n";
    assert_eq!(
        read_series(tabs.as_bytes(), "K", 1.0).unwrap().values,
        vec![1.5, 2.5]
    );
    let semi = "t;K\n0;1e-3\n";
    assert_eq!(
        read_columns(semi.as_bytes(), &["K", "t"]).unwrap(),
        vec![vec![1e-3], vec![0.0]]
    );
}

#[test]
fn a_bad_number_names_its_line_and_column() {
    let text = "time,K_n\n0.0,0.9\n0.2,abc\n";
    let e = read_series(text.as_bytes(), "K_n", 5.0).unwrap_err();
    assert!(
        matches!(&e, CsvError::BadNumber { line: 3, column, text } if column == "K_n" && text == "abc"),
        "{e:?}"
    );
    assert_eq!(
        e.to_string(),
        "line 3, column 'K_n': 'abc' is not a finite number"
    );
}

#[test]
fn non_finite_numbers_are_rejected() {
    let e = read_series("K\n1\nNaN\n".as_bytes(), "K", 5.0).unwrap_err();
    assert!(matches!(e, CsvError::BadNumber { line: 3, .. }), "{e:?}");
    let e = read_series("K\n1\ninf\n".as_bytes(), "K", 5.0).unwrap_err();
    assert!(matches!(e, CsvError::BadNumber { line: 3, .. }), "{e:?}");
}

#[test]
fn a_short_row_names_its_line() {
    let text = "a,b,c\n1,2,3\n4,5\n";
    let e = read_series(text.as_bytes(), "c", 1.0).unwrap_err();
    assert!(
        matches!(
            e,
            CsvError::MissingField {
                line: 3,
                found: 2,
                needed: 3,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(e.to_string().starts_with("line 3:"), "{e}");
}

#[test]
fn a_missing_column_lists_the_columns_there_are() {
    let e = read_series("time,K\n0,1\n".as_bytes(), "V_s", 1.0).unwrap_err();
    assert_eq!(
        e.to_string(),
        "no column 'V_s' in the header; the columns are: time, K"
    );
}

#[test]
fn empty_and_header_only_inputs_are_errors() {
    assert!(matches!(
        read_series("".as_bytes(), "K", 1.0),
        Err(CsvError::NoHeader)
    ));
    assert!(matches!(
        read_series("# only a comment\n".as_bytes(), "K", 1.0),
        Err(CsvError::NoHeader)
    ));
    assert!(matches!(
        read_series("K\n".as_bytes(), "K", 1.0),
        Err(CsvError::NoRows)
    ));
}

#[test]
fn invalid_utf8_names_its_line() {
    let bytes = b"K\n1\n\xff\n";
    let e = read_series(&bytes[..], "K", 1.0).unwrap_err();
    assert!(matches!(e, CsvError::Malformed { line: 3, .. }), "{e:?}");
}

#[test]
fn a_bad_rate_and_a_missing_file_are_errors() {
    let e = read_series("K\n1\n".as_bytes(), "K", 0.0).unwrap_err();
    assert!(matches!(e, CsvError::Series(_)), "{e:?}");
    let e = read_series_file(std::path::Path::new("/nonexistent/run.csv"), "K", 5.0).unwrap_err();
    assert!(e.to_string().starts_with("/nonexistent/run.csv:"), "{e}");
}

#[test]
fn a_run_with_a_gamma_column_is_read() {
    use analysis::csv_input::read_run;
    use analysis::Gamma;
    let text = "t,K_V,Gamma\n0,0.1,2.2\n0.2,0.9,2.3\n";
    let run = read_run(text.as_bytes(), "file.csv", "K_V", Some("Gamma"), 5.0).unwrap();
    assert_eq!(run.label, "file.csv");
    assert_eq!(run.k.values, vec![0.1, 0.9]);
    assert_eq!(run.gamma, Gamma::Series(vec![2.2, 2.3]));
    let run = read_run(text.as_bytes(), "file.csv", "K_V", None, 5.0).unwrap();
    assert_eq!(run.gamma, Gamma::Unknown);
}
